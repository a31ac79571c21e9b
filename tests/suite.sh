#!/usr/bin/env bash
# make test's run of the suite (after it has compiled the tree): the CPU-bound part and the quiet part.
#
# The CPU-bound part (tests not marked quiet) keeps both cores busy: lockstep fleets run as fast as they
# can, and every process's start-up is CPU. The quiet tests are realtime runs whose timing is what they
# check; they mostly wait on the 10 Hz clock (a quarter of two cores, three at a time), so they need the
# CPU when they wake, not much of it.
#
# Where this shell may raise a process's priority (root, or a CAP_SYS_NICE / RLIMIT_NICE that allows it),
# both parts run at once: the quiet part at nice -5, so its processes get the CPU they wake for ahead of
# the CPU-bound part, which soaks up the rest. Elsewhere the quiet part runs after the CPU-bound part, as
# it would fall behind its own clocks beside it at the same priority.
#
#   tests/suite.sh PYTHON JOBS
set -u
PY=${1:-.venv/bin/python}
JOBS=${2:-3}
tmp=$(mktemp -d "${TMPDIR:-/tmp}/fleet-suite.XXXXXX")
MAIN=("$PY" -m pytest -q -n "$JOBS" --dist loadfile -m "not quiet" --durations=25 --basetemp "$tmp/main")
# its own cache folder, so two pytest sessions never write one file at once
QUIET=("$PY" -m pytest -q -n 3 --dist load -m quiet --durations=10 --basetemp "$tmp/quiet"
       -o cache_dir=.pytest_cache/quiet)

base=$(nice)
raised=$(nice -n -5 nice 2>/dev/null || echo "$base")
if [ "$raised" -lt "$base" ]; then
    echo "tests/suite.sh: the quiet tests run beside the rest at nice $raised (their output follows the rest's)"
    nice -n -5 "${QUIET[@]}" > "$tmp/quiet.log" 2>&1 &
    quiet=$!
    "${MAIN[@]}"
    rc_main=$?
    wait "$quiet"
    rc_quiet=$?
    echo "---- the quiet tests (run beside the rest, at nice $raised) ----"
    cat "$tmp/quiet.log"
else
    echo "tests/suite.sh: cannot raise the quiet tests' priority here, so they run after the rest"
    "${MAIN[@]}"
    rc_main=$?
    "${QUIET[@]}"
    rc_quiet=$?
fi
if [ "$rc_main" -eq 0 ] && [ "$rc_quiet" -eq 0 ]; then
    rm -rf "$tmp"
    exit 0
fi
echo "tests/suite.sh: the CPU-bound part exited $rc_main, the quiet part $rc_quiet (their files: $tmp)"
exit 1
