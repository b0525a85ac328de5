"""The tier and worker rules of tests/conftest.py and tests/firmware_fixtures.py."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from firmware_fixtures import InstancePool, instance_numbers  # tests/ is on sys.path

ROOT = Path(__file__).resolve().parents[1]


def test_a_worker_with_too_few_firmware_numbers_fails_only_when_it_takes_one():
    env = {"MAV_SAT_FIRMWARE_INSTANCES": "5,6,7,8,9", "PYTEST_XDIST_WORKER": "gw2", "PYTEST_XDIST_WORKER_COUNT": "3"}
    pool = InstancePool(lambda: instance_numbers(env))  # made at import: must not read the numbers yet
    with pytest.raises(pytest.fail.Exception, match="^3 test workers need at least 6 firmware instance numbers"):
        with pool.take():
            pass
    ok = InstancePool(lambda: instance_numbers({**env, "MAV_SAT_FIRMWARE_INSTANCES": "41,42,43,44,45,46"}))
    with ok.take(2) as block:
        assert block == [45, 46] and ok.free == []
    assert ok.free == [45, 46]


@pytest.mark.slow
def test_xdist_with_a_named_file_and_too_few_firmware_numbers_still_runs_its_tests(tmp_path):
    # the bug: `pytest -n 3 tests/FILE.py -k X` with the default five numbers failed in every worker's
    # conftest import (3 workers need 6), so the run ended with "no tests ran"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "MAV_SAT_"))}
    env.update(HOME=str(tmp_path), MAV_SAT_FIRMWARE_INSTANCES="5,6,7,8,9")
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "3",
                          "tests/test_start.py", "-k", "not nothing_matches_this"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    last = out.stdout.splitlines()[-1]
    assert re.match(r"\d+ passed in ", last) and "failed" not in last and "error" not in last, out.stdout[-2000:]


@pytest.mark.slow
def test_cpu_lanes_keep_the_busy_tests_on_one_worker_per_core(tmp_path):
    # the lanes were never applied: pytest-xdist's workers, where the collection runs, see
    # ``dist == "no"`` (they keep "loadgroup" as an option of its own), so every test went anywhere
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "MAV_SAT_"))}
    env.update(HOME=str(tmp_path))
    out = subprocess.run([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", "-n", "3", "--dist",
                          "loadgroup", "tests/test_start.py"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    ran = re.findall(r"^\[(gw\d+)\] .*PASSED tests/test_start.py::", out.stdout, flags=re.M)
    assert len(ran) >= 4, out.stdout[-2000:]
    assert len(set(ran)) == min(os.cpu_count() or 1, 2), (set(ran), out.stdout[-2000:])  # 3 workers, 2 lanes
