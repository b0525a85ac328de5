"""``argv_from_dataclass`` is the reverse of ``add_dataclass_options``: a configuration written as
options and parsed back is the same configuration, for the defaults and for other values of
every kind of field (int, float, str, bool, Literal, a number triple, ``X | None``,
``tuple[str, ...]``), on a dataclass of each kind and on the real parsers of the processes a
mission starts (``mav-sat fly`` from ControllerConfig, ``python -m mav_sat.sitl`` and the world
around real firmware from SitlConfig)."""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass
from typing import Literal

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

import mav_sat.sitl.__main__ as sitl_main
import mav_sat.sitl.realworld.cli as world_cli
from mav_sat._util.cli_options import (
    add_dataclass_options,
    argv_from_dataclass,
    attach_negative_values,
    overrides_from_args,
)
from mav_sat.cli import parse_args
from mav_sat.commands.fly import config_from_args
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.sitl.config import FaultSpec, SitlConfig, VehicleLimits, sitl_argv


@dataclass(frozen=True)
class Kinds:
    """One field of every kind.

    Attributes:
        count: an int.
        ratio: a float.
        name: a str.
        flag: a bool that is on.
        other: a bool that is off.
        mode: a choice.
        origin: three numbers.
        limit: an int or nothing.
        label: a str or nothing.
        items: repeatable.
    """

    count: int = 3
    ratio: float = 0.5
    name: str = "x"
    flag: bool = True
    other: bool = False
    mode: Literal["a", "b", "c"] = "a"
    origin: str = "47.0,8.0,400.0"
    limit: int | None = None
    label: str | None = None
    items: tuple[str, ...] = ()


TRIPLES = {"origin": "LAT LON ALT"}


def parse_kinds(argv: list[str]) -> Kinds:
    p = argparse.ArgumentParser()
    names = add_dataclass_options(p, Kinds, triples=TRIPLES)
    return Kinds(**overrides_from_args(p.parse_args(attach_negative_values(argv)), names))


def floats(lo: float = -1e9, hi: float = 1e9) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


# any text an argv can carry (no NUL), and text that looks like an option or a negative number
texts = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=20)
origins = st.builds(lambda a, b, c: ",".join(repr(v) for v in (a, b, c)), floats(-89, 89), floats(-180, 180),
                    floats(-400, 5000))


@given(st.builds(Kinds, count=st.integers(-10**9, 10**9), ratio=floats(), name=texts, flag=st.booleans(),
                 other=st.booleans(), mode=st.sampled_from(["a", "b", "c"]), origin=origins,
                 limit=st.none() | st.integers(-10**6, 10**6), label=st.none() | texts,
                 items=st.lists(texts, max_size=3).map(tuple)))
def test_every_kind_of_field_round_trips(cfg):
    assert parse_kinds(argv_from_dataclass(cfg)) == cfg
    assert parse_kinds(argv_from_dataclass(cfg, all_fields=True)) == cfg


def test_defaults_give_no_options_and_all_fields_gives_each():
    assert argv_from_dataclass(Kinds()) == []
    assert parse_kinds([]) == Kinds()
    argv = argv_from_dataclass(Kinds(), all_fields=True)
    assert argv == ["--count=3", "--ratio=0.5", "--name=x", "--flag", "--no-other", "--mode=a",
                    "--origin=47.0,8.0,400.0"]  # None and () by not being given
    assert argv_from_dataclass(Kinds(count=-5, ratio=-1e-3), include=("ratio",)) == ["--ratio=-0.001"]


def test_none_where_the_default_is_not_none_is_refused():
    @dataclass(frozen=True)
    class Bad:
        n: int | None = 3

    with pytest.raises(ValueError, match="--n: no option gives None"):
        argv_from_dataclass(Bad(n=None))


# -- the real parsers ------------------------------------------------------------------------
def _valid(make: typing.Callable[[], typing.Any]) -> typing.Any:
    try:
        return make()
    except ValueError:
        assume(False)


def _varied(cls: type, special: dict[str, st.SearchStrategy[typing.Any]]) -> st.SearchStrategy[dict[str, typing.Any]]:
    """Each field its default or another value: ``special`` by name, else by its type."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if f.name in special:
            other = special[f.name]
        elif typing.get_origin(typ) is Literal:
            other = st.sampled_from(typing.get_args(typ))
        elif typ is bool:
            other = st.booleans()
        elif typ is int:
            other = st.integers(0, 50)
        elif typ is float:
            other = floats(0.01, 100.0)
        elif typ is str:
            other = texts
        else:
            continue
        out[f.name] = st.just(f.default) | other
    return st.fixed_dictionaries(out)


URLS = st.sampled_from(["", "udpin:127.0.0.1:14541", "udpout:10.0.0.2:14550", "tcp:127.0.0.1:5760",
                        "udpin://0.0.0.0:14540", "serial:///dev/ttyUSB0:921600", "/dev/ttyAMA0,57600"])
CONTROLLER_SPECIAL = {
    "agent": st.integers(0, 5), "autopilot_sysid": st.integers(-1, 255), "report_copies": st.integers(1, 10),
    "offboard_port_base": st.integers(1024, 60000), "swarm_port_base": st.integers(1024, 60000),
    "autopilot": URLS, "swarm": URLS | st.just("none"), "ranging": URLS | st.just("none"),
    "area_origin": st.just("") | st.builds(lambda a, b, c: ",".join(repr(v) for v in (a, b, c)),
                                           floats(1, 80), floats(1, 179), floats(-400, 5000)),
    "altitude_m": floats(2.0, 12.0), "alt_layer_m": floats(0.0, 3.0), "alt_min_m": floats(0.0, 2.0),
    "alt_max_m": floats(30.0, 120.0), "arrival_tol_m": floats(0.0, 1.0), "resnap_dist_m": floats(1.0, 10.0),
}


@given(_varied(ControllerConfig, CONTROLLER_SPECIAL))
def test_controller_config_round_trips_through_fly(kw):
    cfg = _valid(lambda: ControllerConfig(**{**kw, "policy": kw["policy"] or "p.npz"}))
    assert config_from_args(parse_args(["fly", *argv_from_dataclass(cfg)])) == cfg


def test_controller_defaults_round_trip_through_fly():
    cfg = ControllerConfig(policy="p.npz")
    assert argv_from_dataclass(cfg) == ["--policy=p.npz"]
    assert config_from_args(parse_args(["fly", *argv_from_dataclass(cfg, all_fields=True)])) == cfg


SITL_SPECIAL = {
    "vehicles": st.integers(1, 6), "episodes": st.integers(1, 50), "targets": st.integers(1, 5),
    "offboard_port_base": st.integers(20000, 30000), "autopilot_port_base": st.integers(30000, 40000),
    "swarm_port_base": st.integers(40000, 50000), "gcs_port": st.integers(1024, 65535),
    "gcs_local_port": st.integers(50000, 55000), "swarm_hub_port": st.integers(55001, 60000),
    "area_origin": origins.filter(lambda t: abs(float(t.split(",")[0])) <= 85), "speedup": floats(0.0, 50.0),
    "physics_dt_s": floats(0.001, 0.1), "swarm_rate_hz": floats(0.1, 100.0), "ranging_rate_hz": floats(0.1, 100.0),
    "range_dropout": floats(0.0, 1.0), "range_false_rate": floats(0.0, 1.0), "flight_alt_m": floats(1.0, 400.0),
    "fault_seed": st.integers(-5, 10**6), "seed": st.integers(-5, 10**6),
}
specs = st.builds(FaultSpec, loss=floats(0, 1), delay_ms=floats(0, 1e4), dup=floats(0, 1), corrupt=floats(0, 1))
limits = st.builds(VehicleLimits, **{f.name: floats(1e-3, 1e4) for f in dataclasses.fields(VehicleLimits)})


def sitl_configs(world: bool) -> st.SearchStrategy[SitlConfig]:
    kinds = ("ranging", "swarm") if world else ("offboard", "gcs", "swarm", "ranging")
    faults = st.lists(st.tuples(st.sampled_from(kinds), st.none() | st.integers(0, 0), specs), max_size=3)
    times = floats(0.0, 1e5)
    blackouts = st.lists(st.tuples(st.integers(0, 0), times, times).map(lambda t: (t[0], *sorted(t[1:]))),
                         max_size=2)

    def build(kw: dict[str, typing.Any], lim: VehicleLimits, fl: list, kh: list, sb: list) -> SitlConfig:
        if world:
            kw = {k: v for k, v in kw.items() if k in world_cli.WORLD_FIELDS}
            return _valid(lambda: SitlConfig(persona="px4", faults=tuple(fl), sensor_blackouts=tuple(sb), **kw))
        return _valid(lambda: SitlConfig(limits=lim, faults=tuple(fl), kill_heartbeat=tuple(kh),
                                         sensor_blackouts=tuple(sb), **kw))

    return st.builds(build, _varied(SitlConfig, SITL_SPECIAL), limits, faults,
                     st.lists(st.tuples(st.integers(0, 0), times), max_size=2), blackouts)


@given(sitl_configs(world=False))
def test_sitl_config_round_trips_through_the_sitl(cfg):
    args = sitl_main.build_parser().parse_args(attach_negative_values(sitl_argv(cfg)))
    assert sitl_main.config_from_args(args) == cfg


@given(sitl_configs(world=True))
def test_sitl_config_round_trips_through_the_world(cfg):
    argv = ["--firmware", "px4-sih", "--instances", "1", *sitl_argv(cfg, world=True)]
    args = world_cli.build_parser().parse_args(attach_negative_values(argv))
    got = SitlConfig(persona="px4", faults=tuple(world_cli.parse_fault(t) for t in args.fault),
                     sensor_blackouts=tuple(world_cli.parse_blackout(t) for t in args.sensor_blackout),
                     **overrides_from_args(args, args._names))
    assert got == cfg


def test_sitl_defaults_give_no_options():
    assert sitl_argv(SitlConfig()) == [] and sitl_argv(SitlConfig(), world=True) == []


# -- mav-sat mission: its options from MissionOptions, its config the runner's ------------------
def test_mission_options_give_the_runners_configurations():
    from mav_sat.commands.mission import MissionOptions, mission_config
    from mav_sat.experiments.harness.mission import Faults, FirmwareMissionConfig, MissionConfig

    assert mission_config(MissionOptions(vehicles=2, policy="p.npz"), set()) == \
        MissionConfig(vehicles=2, policy="p.npz")
    assert mission_config(MissionOptions(vehicles=2, policy="p.npz", firmware="px4-sih"), set()) == \
        FirmwareMissionConfig(vehicles=2, policy="p.npz", stack="px4-sih")
    args = parse_args(["mission", "--vehicles", "3", "--policy", "p.npz", "--episodes-file", "e.json", "--firmware",
                       "arducopter", "--speedup", "2", "--autopilot-param", "A=1", "--autopilot-param", "B_C=-2.5",
                       "--faults", "noise=0.5", "--instance-base", "11", "--keep-logs", "logs"])
    given = overrides_from_args(args, args._mission_names)
    assert mission_config(MissionOptions(**given), set(given)) == FirmwareMissionConfig(
        vehicles=3, policy="p.npz", stack="arducopter", episodes=None, seed=None, episodes_file="e.json",
        speed_factor=2.0, autopilot_params=(("A", 1.0), ("B_C", -2.5)), faults=Faults(noise_m=0.5),
        instance_base=11, keep_logs="logs")


def test_mission_speedup_help_names_each_runners_default(capsys):
    from mav_sat.experiments.harness.mission import FirmwareMissionConfig, MissionConfig

    with pytest.raises(SystemExit):
        parse_args(["mission", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default: {MissionConfig.speedup:g} for the fake" in text
    assert f"; {FirmwareMissionConfig.speed_factor:g} for real firmware" in text
