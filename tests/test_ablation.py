"""The ablation study (mav_sat.experiments.studies.ablation): its tasks, one tiny run, its table."""

from __future__ import annotations

from pathlib import Path

import pytest

from mav_sat.experiments.harness.sweep import Task
from mav_sat.experiments.studies import ablation


def test_tasks_name_every_variant_seed_and_carry_the_code_version() -> None:
    names = list(ablation.VARIANTS)[:2]
    tasks = ablation.tasks_for(names, [2, 4], ["D", "G"], 3)
    assert len(tasks) == 2 * 2 * 2 * 3 and len({t.key for t in tasks}) == len(tasks)
    assert tasks[0].key == "paper_defaults_2_6_rows_per_tiling/N2_D/seed1000"
    assert {t.payload["coder"].get("bits") for t in tasks} == {None, 4}
    assert len({t.code_version for t in tasks}) == 1 and tasks[0].code_version.startswith("mav_sat ")


@pytest.mark.parametrize(("args", "message"), [
    ((["nope"], [2], ["D"], 1), "unknown ablation variant"),
    ((["gamma 0.95"], [2], ["X"], 1), "rewards must be"),
    ((["gamma 0.95"], [0], ["D"], 1), "agents and seeds"),
])
def test_bad_arguments_are_refused(args: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ablation.tasks_for(*args)


def test_tiny_run_and_table(tmp_path: Path) -> None:
    pytest.importorskip("numba")
    t = ablation.tasks_for(["gamma 0.95"], [2], ["D"], 1, eval_episodes=20)[0]
    tiny = Task(t.key, t.fn, {**t.payload, "train": {**t.payload["train"], "episodes": 200,
                                                       "chunk_episodes": 100}}, t.cost, t.code_version)
    rows = ablation.run_ablation([tiny], tmp_path, workers=1, progress=False)
    assert len(rows) == 1 and rows[0]["variant"] == "gamma 0.95" and 0 <= rows[0]["mean_f"] <= 60
    again = ablation.run_ablation([tiny], tmp_path, workers=1, progress=False)
    assert again == rows
    md = ablation.table_markdown(rows, ["gamma 0.95"], [2], ["D"])
    assert f"| gamma 0.95 | 2 | D | {rows[0]['mean_f']:.2f} ± 0.00 | 1 |" in md


def test_beyond_tasks_name_variant_config_seed_and_refuse_unknown_names(tmp_path: Path) -> None:
    names = ["paper (100,000 episodes)", "scaled (tile widths with the area, shaping 0.05 / m)"]
    tasks = ablation.beyond_tasks(names, ["n4_m4"], [1, 2], policy_dir=tmp_path)
    assert [t.key for t in tasks][:2] == ["beyond/p1/n4_m4", "beyond/paper_100_000_episodes/n4_m4/seed1"]
    assert len(tasks) == 1 + 2 * 2 and {t.payload.get("method") for t in tasks[1:]} == {"paper", "scaled"}
    want = tmp_path / "scaled_tile_widths_with_the_area_shaping_0_05_m" / "n4_m4_seed2.npz"
    assert tasks[-1].payload["policy_out"] == str(want)
    with pytest.raises(ValueError, match="unknown variant"):
        ablation.beyond_tasks(["nope"], ["n4_m4"], [1])
    with pytest.raises(ValueError, match="n9_m9"):
        ablation.beyond_tasks(names, ["n9_m9"], [1])


def test_beyond_table_ratios_and_min_seed() -> None:
    rows = [{"kind": "p1", "config": "n4_m4", "p1_mean": 100.0}]
    rows += [{"variant": "v", "config": "n4_m4", "seed": s, "mean_f": f, "cpu_s": 10.0}
             for s, f in ((1, 80.0), (2, 90.0))]
    table = ablation.beyond_table(rows, ["v"], ["n4_m4"])
    assert "| v | n4_m4 | 85.00 ± 5.00 | 0.941 | 100.00 | 85.0 % | 2 | 10 |" in table
