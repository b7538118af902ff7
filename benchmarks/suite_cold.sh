#!/usr/bin/env bash
# The test suite from an empty kernel cache, as CI runs it: a fresh clone of this repository at REV (default
# HEAD) in a temporary folder, Taichi's offline cache pointed at an empty folder, then that clone's .ci/run.
# Prints the commit, pytest's summary and the whole .ci/run's wall time.  Run two commits one after the other on
# a quiet machine and compare the ratio (docs/performance.md, "The test suite from an empty kernel cache"):
#   benchmarks/suite_cold.sh be1b0bc; benchmarks/suite_cold.sh HEAD
# PYTEST_EXTRA is PYTEST_ADDOPTS (default --durations=15); ONE_PROCESS=1 drops the clone's "-n auto" (pytest-xdist)
# from its .ci/run, so that the suite runs in one process as it did before the workers (tests/test_docs.py's check
# that .ci/run runs the README's command then fails, as it should).
set -uo pipefail
rev="${1:-HEAD}"
src="$(cd "$(dirname "$0")/.." && pwd)"
d="$(mktemp -d "${TMPDIR:-/tmp}/suite_cold.XXXX")"
git clone -q "$src" "$d/repo" && cd "$d/repo" && git checkout -q "$(git -C "$src" rev-parse "$rev")" || exit 2
git log --oneline -1
[ "${ONE_PROCESS:-0}" = 1 ] && sed -i 's/ -n auto$//' .ci/run
export TI_OFFLINE_CACHE_FILE_PATH="$d/cache"
export PYTEST_ADDOPTS="${PYTEST_EXTRA:---durations=15}"
s=$(date +%s)
.ci/run
rc=$?
echo "suite_cold: $(git rev-parse --short HEAD) rc=$rc ci_wall_s=$(( $(date +%s) - s )) folder=$d"
exit $rc
