"""A compromised fleet process cannot borrow another role's credentials from a default ``fleet up``.

The whole run goes without privileges (root's user id, every capability dropped, as an ordinary
user's processes run): a privileged process may read any other, so only one without privileges
can show what one of the fleet's own processes could get. A probe of that same user, equally
unprivileged (tests/credential_probe.py), stands in for a compromised agent: while the run starts
it copies every descriptor it can of each fleet process the moment it appears; once all are up it
tries every read this user has on their secrets, asks the launcher's hand-over for credentials
itself, and reads every file of the run directory. Its control process shows that the same reads
work where nothing stops them.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from tests.conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                                reason="needs root (to drop its capabilities for the run) and setpriv")
ROLES = "up,world,record,r0,r1,r2,r3"  # fleet up (which holds them all), and diamond's processes


def _unprivileged(args: list[str]) -> list[str]:
    """``args`` with no capability at all, and none to regain on exec."""
    return ["setpriv", "--inh-caps=-all", "--ambient-caps=-all", "--bounding-set=-all", "--no-new-privs", *args]


@pytest.fixture(scope="module")
def probed_run():
    base = Path(tempfile.mkdtemp(prefix="fleet-unprivileged-"))
    try:
        out = base / "run"
        up = subprocess.Popen(_unprivileged([sys.executable, "-m", "fleet", "up", str(SCENARIOS / "diamond.toml"),
                                             "--out", str(out), "--no-plot"]),
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        probe_args = [sys.executable, str(ROOT / "tests" / "credential_probe.py"), str(out), ROLES, str(up.pid)]
        probe = subprocess.run(_unprivileged(probe_args), cwd=ROOT, capture_output=True, text=True, timeout=180)
        _stdout, stderr = up.communicate(timeout=600)
        summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
        yield json.loads(probe.stdout or "{}"), probe.stderr, up.returncode, stderr, summary, out
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_the_fleet_runs_unprivileged_with_its_run_credentials(probed_run) -> None:
    _report, _perr, rc, stderr, summary, out = probed_run
    assert rc == 0, stderr[-2000:]
    assert summary["success"] and summary["collisions"] == 0 and summary["security"] == "per-run"
    assert not (out / "credentials").exists()  # removed with the run


def test_no_process_of_the_same_user_can_read_another_ones_secrets(probed_run) -> None:
    report, perr, *_ = probed_run
    assert report, perr
    assert report["missing"] == [], report  # it saw the world, the recorder and every agent running
    for role, reads in report["reads"].items():
        assert set(reads.values()) == {"PermissionError"}, (role, reads)
    # the same reads on an ordinary process of that user work: the probe is not blind
    assert report["control"] == {"environ": "ok", "fd_open": "ok", "mem": "ok", "pidfd_getfd": "ok"}


def test_descriptors_copied_at_start_up_carry_no_secret(probed_run) -> None:
    report, *_ = probed_run
    # before a process hardens itself the probe may copy its descriptors, but the secret is not in it yet
    assert report["secret_bytes_from_grabbed"] == 0, report


def test_the_hand_over_gives_nothing_to_another_process(probed_run) -> None:
    report, _perr, _rc, _stderr, summary, _out = probed_run
    assert len(report["handover"]) == 1 and set(report["handover"].values()) == {0}, report
    # the world, the recorder and the four agents each got theirs, once; the probe's ask was refused and counted
    assert summary["credentials"] == {"handed": 6, "refused": 1}, summary.get("credentials")


def test_only_the_operators_key_is_on_disk_during_the_run(probed_run) -> None:
    report, *_ = probed_run
    # no role's key, no CA key, no password dictionary (the world read it, then it was removed); the
    # operator's files are the person's, for fleet formation set --out RUN, and grant formation requests only
    assert report["key_files"] == ["credentials/operator.json5", "credentials/operator.key"], report
