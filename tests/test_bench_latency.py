"""tools/bench_latency.py measures a controller that flies: built by ``mav-sat fly``'s composition
root and ticked through its public ``step()`` against the fake sitl, its setpoints reach the
autopilot and every timed decision is one the controller took.

Regression: the benchmark set the controller's phase and called protocol functions itself; on
the flight state machine (whose tick streams the setpoint) it timed decisions whose setpoints
never went out ("0 setpoints received over loopback"). No wall time is asserted (a busy host).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mav_sat.bench import latency

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def test_a_short_run_flies_its_decisions_and_the_sitl_receives_its_setpoints():
    res = latency.run(decisions=3, policy_path=N4, speedup=5.0, seed=1, warmup=1)
    assert res["setpoints_received"] > 0, res
    assert res["setpoints_sent"] > 0 and res["steps_flown"] == 4, res
    assert res["exit_code"] == 0, res
    for piece in latency.PIECES:
        assert len(res["pieces"][piece]) == 3, (piece, res["pieces"][piece])
    assert (res["pieces"]["compute"] > 0).all() and (res["pieces"]["tick_cpu"] > 0).all(), res["pieces"]
