"""``python -m fleet``: the same as the ``fleet`` console script."""

import sys

if "--zenoh-config-from" in sys.argv:  # fleet up hands this process credentials: first, none of its user may read it
    from transport.handover import harden

    harden()

from fleet.cli import main

raise SystemExit(main())
