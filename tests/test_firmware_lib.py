"""mav_sat.experiments.harness.firmware / netns: finding the firmware, and the namespace's isolation
(no firmware run)."""

from __future__ import annotations

import socket

import pytest

from mav_sat.experiments.harness.firmware import ArduCopterFirmware, Px4SihFirmware, find_firmware
from mav_sat.experiments.harness.netns import NetNamespace, namespaces_unavailable


def _fake_px4(d):
    (d / "bin").mkdir(parents=True)
    (d / "bin" / "px4").write_text("")
    (d / "etc").mkdir()
    return d


def test_px4_sih_dir_wins_and_a_wrong_one_is_a_reason(tmp_path):
    good = _fake_px4(tmp_path / "build")
    fw, why = find_firmware("px4-sih", {"PX4_SIH_DIR": str(good)}, repo_root=tmp_path / "nowhere" / "repo")
    assert isinstance(fw, Px4SihFirmware) and fw.root == good and why == ""
    fw, why = find_firmware("px4-sih", {"PX4_SIH_DIR": str(tmp_path / "empty")}, repo_root=tmp_path / "x" / "repo")
    assert fw is None and "PX4_SIH_DIR" in why and "docs/real-autopilots.md" in why and "\n" not in why


def test_shared_autopilots_beside_the_repo_or_a_parent_is_found(tmp_path):
    _fake_px4(tmp_path / "shared" / "autopilots" / "px4-sih")
    ac = tmp_path / "shared" / "autopilots" / "arducopter"
    ac.mkdir()
    (ac / "arducopter").write_text("")
    (ac / "copter.parm").write_text("")
    for repo in (tmp_path / "main", tmp_path / "wt" / "name"):  # a checkout, and a worktree one level deeper
        fw, _ = find_firmware("px4-sih", {}, repo_root=repo)
        assert isinstance(fw, Px4SihFirmware)
        fw2, _ = find_firmware("arducopter", {}, repo_root=repo)
        assert isinstance(fw2, ArduCopterFirmware) and fw2.defaults == ac / "copter.parm"


def test_nothing_found_gives_one_line_reasons(tmp_path):
    for kind, var in (("px4-sih", "PX4_SIH_DIR"), ("arducopter", "ARDUCOPTER_BIN")):
        fw, why = find_firmware(kind, {}, repo_root=tmp_path / "a" / "b" / "c" / "repo")
        assert fw is None and var in why and "docs/real-autopilots.md" in why and "\n" not in why
    fw, why = find_firmware("arducopter", {"ARDUCOPTER_BIN": str(tmp_path / "nope")}, repo_root=tmp_path / "r")
    assert fw is None and "ARDUCOPTER_DEFAULTS" in why
    with pytest.raises(ValueError, match="px4-sih, arducopter"):
        find_firmware("gazebo", {})


@pytest.mark.skipif(namespaces_unavailable() is not None, reason=f"{namespaces_unavailable()}")
def test_namespace_sockets_see_only_their_own_loopback():
    host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host.bind(("127.0.0.1", 0))
    host.settimeout(0.3)
    port = host.getsockname()[1]
    with NetNamespace() as ns:
        with ns.entered():
            inner = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            inner_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        inner_rx.bind(("127.0.0.1", port))  # the same port is free in there: another stack
        inner_rx.settimeout(2.0)
        inner.sendto(b"ping", ("127.0.0.1", port))
        assert inner_rx.recvfrom(16)[0] == b"ping"  # lo is up inside
        with pytest.raises(TimeoutError):
            host.recvfrom(16)  # ... and nothing crossed to the host's loopback
        out = ns.run(["ip", "-o", "link"], timeout_s=10, capture_output=True, text=True)
        assert out.returncode == 0 and [ln.split(":")[1].strip() for ln in out.stdout.splitlines()] == ["lo"]
        for s in (inner, inner_rx):
            s.close()
    host.close()
