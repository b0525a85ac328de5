"""Scenario fields, closed-form target motion, episode sampling and episodes files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mav_sat.learning.episodes import (
    EpisodesFileError,
    fig3_episode,
    load_episodes_file,
    resolve_episodes,
    sample_episodes,
    save_episodes_file,
)
from mav_sat.learning.scenario import ENV_ID, Scenario, target_positions


def test_paper_defaults():
    s = Scenario()
    assert ENV_ID == "search_track_v0"
    assert (s.area_x_m, s.area_y_m, s.horizon_steps, s.n_targets, s.detection_radius_m) == (50, 50, 30, 2, 5)
    assert s.n_actions == 9
    assert s.action_names == ("stay", "+x1", "+x3", "+y1", "+y3", "-x1", "-x3", "-y1", "-y3")
    np.testing.assert_array_equal(s.action_deltas_m[2], [3, 0])
    np.testing.assert_array_equal(s.action_deltas_m[8], [0, -3])
    assert s.max_f == 60


@pytest.mark.parametrize("bad", [dict(area_x_m=-1.0), dict(n_agents=0), dict(horizon_steps=0),
                                 dict(agent_start_m=(60.0, 1.0)), dict(target_entry="everywhere"),
                                 dict(detection_radius_m=float("nan")), dict(env_id="search_track_v9")])
def test_invalid_scenario_is_refused(bad):
    with pytest.raises(ValueError, match="invalid Scenario"):
        Scenario(**bad)


def test_scenario_dict_round_trip():
    s = Scenario(n_agents=3, step_lengths_m=(1.0, 2.0, 4.0))
    assert Scenario.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(ValueError, match="unknown Scenario field"):
        Scenario.from_dict({**s.to_dict(), "wind": 3})


def test_targets_fly_straight_at_speed_then_hover():
    s = Scenario()
    start, poi = np.array([[0.0, 47.0]]), np.array([[21.0, 25.0]])
    dist = np.linalg.norm(poi - start)
    p1 = target_positions(s, start, poi, 1.0)
    assert np.linalg.norm(p1 - start) == pytest.approx(s.target_speed_m_s)
    np.testing.assert_allclose(target_positions(s, start, poi, dist + 5.0), poi)
    # Fig. 3 of the paper: [x, vx, y, vy] = [0, 0.69, 47, -0.72]
    v = (target_positions(s, start, poi, 2.0) - target_positions(s, start, poi, 1.0))[0]
    np.testing.assert_allclose(v, [0.69, -0.72], atol=0.01)


def test_sampled_episodes_follow_the_target_model():
    s = Scenario()
    e = sample_episodes(s, 500, 7)
    assert np.all(e.starts_m[:, 0, 0] == 0.0) and np.all(e.starts_m[:, 1, 0] == 50.0)
    assert e.starts_m[:, :, 1].min() >= 0 and e.starts_m[:, :, 1].max() <= 50
    assert e.pois_m.min() >= 20 and e.pois_m.max() <= 30
    again = sample_episodes(s, 500, 7)
    np.testing.assert_array_equal(e.starts_m, again.starts_m)
    assert not np.array_equal(e.pois_m, sample_episodes(s, 500, 8).pois_m)


def test_all_sides_entry():
    s = Scenario(n_targets=4, target_entry="all_sides")
    e = sample_episodes(s, 10, 0)
    assert np.all(e.starts_m[:, 2, 1] == 0.0) and np.all(e.starts_m[:, 3, 1] == 50.0)


def test_episodes_file_round_trip(tmp_path):
    s = Scenario()
    e = sample_episodes(s, 5, 3)
    p = tmp_path / "eps.json"
    save_episodes_file(p, e)
    back = load_episodes_file(p, s)
    np.testing.assert_array_equal(back.starts_m, e.starts_m)
    np.testing.assert_array_equal(back.pois_m, e.pois_m)
    np.testing.assert_array_equal(resolve_episodes(s, None, None, p).pois_m, e.pois_m)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("not json", "not valid JSON"),
        ("{}", "non-empty JSON list"),
        ("[]", "no episodes"),
        ('[{"targets": [{"start": [0, 1], "poi": [25, 25]}]}]', "episode 0: targets must be a list of 2"),
        ('[{"targets": [{"start": [0, 1], "poi": [25, 25]}, {"start": [50, 1]}]}]',
         'episode 0, target 1: expected exactly the fields "start" and "poi"'),
        ('[{"targets": [{"start": [0, 1], "poi": [25, 25]}, {"start": [50, 1], "poi": [25, 25]}]},'
         ' {"targets": [{"start": [0, 1], "poi": [25, 99]}, {"start": [50, 1], "poi": [25, 25]}]}]',
         "episode 1, target 0, field poi: .* outside the area"),
        ('[{"targets": [{"start": [0, "a"], "poi": [25, 25]}, {"start": [50, 1], "poi": [25, 25]}]}]',
         "episode 0, target 0, field start: expected \\[x, y\\]"),
        ('[{"targets": [], "wind": 1}]', "unknown field"),
    ],
)
def test_invalid_episodes_file_names_episode_and_field(tmp_path, content, message):
    p = tmp_path / "bad.json"
    p.write_text(content)
    with pytest.raises(EpisodesFileError, match=message):
        load_episodes_file(p, Scenario())


def test_missing_episodes_file(tmp_path):
    with pytest.raises(EpisodesFileError, match="cannot read episodes file"):
        load_episodes_file(tmp_path / "nope.json", Scenario())


def test_fig3_episode():
    e = fig3_episode()
    assert len(e) == 1
    np.testing.assert_array_equal(e.starts_m[0], [[0, 47], [50, 4]])
