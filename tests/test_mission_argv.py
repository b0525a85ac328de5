"""The mission runner's children get what the hand-written command lines gave them before the
runner made them from the config dataclasses: the argv of each (the sitl, the world around real
firmware, every ``mav-sat fly``) parsed by the child's own parser gives the same configuration as
the old argv, copied here for one mission of each backend (with faults). Nothing is started."""

from __future__ import annotations

from pathlib import Path

import pytest

import mav_sat.sitl.__main__ as sitl_main
import mav_sat.sitl.realworld.cli as world_cli
from mav_sat._util.cli_options import attach_negative_values, overrides_from_args
from mav_sat.cli import parse_args
from mav_sat.commands.fly import config_from_args
from mav_sat.experiments.harness.firmware import Px4SihFirmware
from mav_sat.experiments.harness.mission import Faults, FirmwareMissionConfig, MissionConfig
from mav_sat.experiments.harness.mission.fake import FakeBackend
from mav_sat.experiments.harness.mission.real import FirmwareBackend
from mav_sat.experiments.harness.mission.runner import Mission, fly_argv
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.policy import load_policy
from mav_sat.sitl.config import SitlConfig

ROOT = Path(__file__).resolve().parent.parent
WORK = Path("/nonexistent/mission")
FAULTS = Faults(noise_m=0.5, loss=0.2, delay_ms=100.0)
ORIGIN = "47.397742,8.545594,488.0"


def _mission(policy: str) -> Mission:
    return Mission(policy=load_policy(policy), episodes=[0, 1], sim_f=None, work=WORK, deadline=0.0, wall0=0.0)


def _sitl(argv: list[str]) -> tuple[SitlConfig, dict]:
    args = sitl_main.build_parser().parse_args(attach_negative_values(argv))
    return sitl_main.config_from_args(args), overrides_from_args(args, args._sc_names)


def _world(argv: list[str]) -> tuple:
    a = world_cli.build_parser().parse_args(attach_negative_values(argv))
    cfg = SitlConfig(persona="px4", faults=tuple(world_cli.parse_fault(t) for t in a.fault),
                     **overrides_from_args(a, a._names))
    return cfg, a.firmware, a.instances, a.speedup, a.gcs_port, a.homes_m, a.ranging_port_base, a.sensor_blackout


def _fly(argv: list[str]) -> ControllerConfig:
    return config_from_args(parse_args(argv[argv.index("fly"):]))


def _controller(backend, m: Mission, i: int, n: int) -> list[str]:
    return fly_argv(ControllerConfig(policy=backend.cfg.policy, agent=i, vehicles=n, targets=2, json=True, arm=True,
                                     **backend.controller(m, i)))


def test_the_fakes_children_get_what_they_got():
    policy = str(ROOT / "policies" / "n4_d.npz")
    fake = FakeBackend(MissionConfig(vehicles=4, policy=policy, episodes=2, seed=11, speedup=2.5, port_base=31000,
                                     faults=FAULTS))
    m = _mission(policy)
    old = ["--vehicles", "4", "--persona", "px4", "--speedup", "2.5", "--episodes-file", str(WORK / "episodes.json"),
           "--truth", str(WORK / "truth.jsonl"), "--targets", "2", "--json", "--offboard-port-base", "31000",
           "--autopilot-port-base", "31010", "--gcs-port", "31020", "--gcs-local-port", "31021",
           "--swarm-hub-port", "31029", "--swarm-port-base", "31030", "--range-noise-m", "0.5",
           *sum((["--fault", f"{k}:loss=0.2,delay_ms=100.0"] for k in ("offboard", "ranging", "swarm")), [])]
    assert fake.world_argv(m)[1:3] == ["-m", "mav_sat.sitl"]
    assert _sitl(fake.world_argv(m)[3:]) == _sitl(old)
    for i in range(4):
        old = ["fly", "--policy", policy, "--agent", str(i), "--backend", "pymavlink", "--flavour", "px4",
               "--vehicles", "4", "--targets", "2", "--offboard-port-base", "31000", "--swarm-port-base", "31030",
               "--json", "--area-origin", ORIGIN, "--arm"]
        assert _fly(_controller(fake, m, i, 4)) == _fly(old)


def test_the_firmware_missions_children_get_what_they_got():
    policy = str(ROOT / "policies" / "n2_d.npz")
    real = FirmwareBackend(FirmwareMissionConfig(vehicles=2, policy=policy, stack="px4-sih", instance_base=8,
                                                 faults=FAULTS))
    real.fw = Px4SihFirmware(Path("/nonexistent/px4"))  # only its port rule is read
    m = _mission(policy)
    real.prepare(m)
    old = ["--firmware", "px4-sih", "--instances", "8,9", "--speedup", "1.0", "--vehicles", "2", "--targets", "2",
           "--episodes-file", str(WORK / "episodes.json"), "--truth", str(WORK / "truth.jsonl"), "--json",
           f"--area-origin={ORIGIN}", "--homes-m", "22.5,15.0 27.5,15.0", "--alt-layer-m", "3.0",
           "--ready-tol-m", "1.0", "--swarm-hub-port", "14699", "--swarm-port-base", "14700",
           "--ranging-port-base", "14800", "--range-noise-m", "0.5",
           "--fault", "ranging:loss=0.2,delay_ms=100.0", "--fault", "swarm:loss=0.2,delay_ms=100.0"]
    assert real.world_argv(m)[1:3] == ["-m", "mav_sat.sitl.realworld"]
    assert _world(real.world_argv(m)[3:]) == _world(old)
    for i in range(2):
        old = ["fly", "--policy", policy, "--agent", str(i), "--autopilot", f"udpin:0.0.0.0:{14548 + i}",
               "--flavour", "px4", "--swarm", f"udpin:127.0.0.1:{14700 + i}", "--ranging",
               f"udpin:127.0.0.1:{14800 + i}", "--vehicles", "2", "--targets", "2", f"--area-origin={ORIGIN}",
               "--altitude-m", "10.0", "--alt-layer-m", "3.0", "--resnap-dist-m", "5.0", "--scan-wait-s", "0.15",
               "--report-wait-s", "0.25", "--json", "--arm"]
        assert _fly(_controller(real, m, i, 2)) == _fly(old)


@pytest.mark.parametrize("base, n, ok", [(51, 4, True), (11, 4, True), (38, 4, True), (8, 4, False), (10, 1, False)])
def test_a_px4_team_takes_no_instance_10(base, n, ok):
    """PX4 instance i sends its companion link to UDP 14540 + i: 10 is the ground station's 14550."""
    policy = str(ROOT / "policies" / "n4_d.npz")
    make = lambda: FirmwareMissionConfig(vehicles=n, policy=policy, stack="px4-sih", instance_base=base)  # noqa: E731
    if ok:
        assert make().instance_base == base
    else:
        with pytest.raises(Exception, match="PX4 teams need no instance 10"):
            make()
