"""The Table 2 runner: statistics, outputs, determinism regardless of n_jobs."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

from dbnlab.decision.behaviors import (
    paired_comparison,
    parse_behaviors,
    run_behaviors,
    table2,
    wilson_interval,
)
from dbnlab.decision.controller import DecisionSettings
from dbnlab.errors import ParameterError


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(0, 2)
    assert lo == 0.0 and hi == pytest.approx(65.7620, abs=1e-3)
    lo, hi = wilson_interval(29, 30)
    assert lo == pytest.approx(83.3296, abs=1e-3) and hi == pytest.approx(99.4091, abs=1e-3)
    lo, hi = wilson_interval(30, 30)
    assert hi == pytest.approx(100.0) and lo == pytest.approx(100 * 30 / (30 + 1.959963984540054**2), abs=1e-6)


def test_table2_from_runs():
    runs = pd.DataFrame({
        "behavior": ["efficient"] * 3 + ["random"] * 2,
        "status": ["end", "end", "fail", "fail", "end"],
        "fail_cause": ["", "", "timeout", "estop", ""],
        "duration_s": [20.0, 30.0, 50.0, 10.0, 70.0],
        "aggressive_s": [4.0, 2.0, 0.0, 1.0, 1.0],
        "shy_s": [0.0, 0.0, 6.0, 0.0, 2.0],
        "min_person_distance_m": [0.5, 0.7, 0.6, 0.2, 0.4],
    })
    t = table2(runs).set_index("behavior")
    assert list(t.index) == ["random", "efficient"]
    e = t.loc["efficient"]
    assert e["runs"] == 3 and e["success_pct"] == pytest.approx(200 / 3)
    assert e["mean_time_s"] == 25.0 and e["std_time_s"] == pytest.approx(7.0710678)
    assert e["aggressive_s"] == 2.0 and e["fail_causes"] == "timeout:1"
    assert e["paper_mean_time_s"] == 25.4


def _paired_runs(ref_times, ref_status, times, status, behavior="efficient", extra_ref=0):
    """Runs of hand-tuned and ``behavior`` on worlds (map m0/m1, run index), the reference with
    ``extra_ref`` more runs per map that the other never met."""
    rows = []
    n = len(times)
    for i in range(n):
        world = {"map": f"m{i % 2}", "run": i // 2}
        rows.append({"behavior": "hand-tuned", **world, "status": ref_status[i], "duration_s": ref_times[i]})
        rows.append({"behavior": behavior, **world, "status": status[i], "duration_s": times[i]})
    for j in range(extra_ref):
        for m in range(2):
            rows.append({"behavior": "hand-tuned", "map": f"m{m}", "run": n // 2 + 1 + j,
                         "status": "fail", "duration_s": 9.0})
    return pd.DataFrame(rows).sample(frac=1.0, random_state=3)  # row order must not matter


def test_paired_comparison_counts_the_worlds_and_tests_the_discordant_ones():
    ref_t = [40.0, 50.0, 60.0, 45.0, 55.0, 48.0, 52.0, 47.0]
    ref_s = ["end"] * 8
    t = [30.0, 45.0, 70.0, 35.0, 44.0, 20.0, 30.0, 40.0]
    s = ["end", "end", "end", "end", "end", "end", "fail", "fail"]
    out = paired_comparison(_paired_runs(ref_t, ref_s, t, s, extra_ref=3), rng=np.random.default_rng(0))
    assert list(out["behavior"]) == ["efficient"]
    r = out.iloc[0]
    # the reference's 6 runs the other never met are not worlds of the pair
    assert (r["worlds"], r["both_succeeded"], r["only_behavior"], r["only_reference"]) == (8, 6, 0, 2)
    assert r["mcnemar_p"] == pytest.approx(0.5)  # 2 discordant worlds, both one way: 2 / 2^2
    both = slice(0, 6)
    gain = 100 * (1 - np.mean(t[both]) / np.mean(ref_t[both]))
    assert r["time_gain_pct"] == pytest.approx(gain)
    assert r["time_gain_lo"] < gain < r["time_gain_hi"]
    # six discordant worlds one way: 2 / 2^6; none either way: 1
    six = paired_comparison(_paired_runs(ref_t, ["fail"] * 6 + ["end"] * 2, t, ["end"] * 8),
                            rng=np.random.default_rng(0)).iloc[0]
    assert six["only_behavior"] == 6 and six["mcnemar_p"] == pytest.approx(2 / 64)
    none = paired_comparison(_paired_runs(ref_t, ref_s, t, ref_s), rng=np.random.default_rng(0)).iloc[0]
    assert none["only_behavior"] == none["only_reference"] == 0 and none["mcnemar_p"] == 1.0


def test_paired_comparison_resamples_worlds_in_pairs():
    """A behaviour 20 % faster in every world is 20 % faster in every bootstrap draw, however
    the worlds' times vary; resampling the two behaviours apart would widen the interval."""
    ref_t = list(np.linspace(30.0, 90.0, 10))
    out = paired_comparison(_paired_runs(ref_t, ["end"] * 10, [0.8 * x for x in ref_t], ["end"] * 10),
                            n_boot=500, rng=np.random.default_rng(1)).iloc[0]
    assert out["time_gain_pct"] == pytest.approx(20.0)
    assert out["time_gain_lo"] == pytest.approx(20.0) and out["time_gain_hi"] == pytest.approx(20.0)
    again = paired_comparison(_paired_runs(ref_t, ["end"] * 10, [0.8 * x for x in ref_t], ["end"] * 10),
                              n_boot=500, rng=np.random.default_rng(1)).iloc[0]
    pd.testing.assert_series_equal(out, again)
    # two behaviours with the same navigations get the same interval, whatever their order
    t = [25.0, 50.0, 45.0, 70.0, 30.0, 55.0]
    twins = pd.concat([_paired_runs(ref_t[:6], ["end"] * 6, t, ["end"] * 6, behavior=b)
                       for b in ("efficient", "efficient-no-confidence")]).drop_duplicates()
    a, b = paired_comparison(twins, n_boot=200, rng=np.random.default_rng(5)).iloc[:, 2:].to_numpy()
    np.testing.assert_array_equal(a, b)
    assert a[-2] < a[-1]


def test_paired_comparison_without_shared_successes_or_reference():
    out = paired_comparison(_paired_runs([40.0, 50.0], ["end", "fail"], [30.0, 20.0], ["fail", "end"]),
                            rng=np.random.default_rng(0)).iloc[0]
    assert out["both_succeeded"] == 0 and np.isnan(out["time_gain_pct"]) and np.isnan(out["time_gain_lo"])
    assert out["mcnemar_p"] == 1.0  # one world each way
    runs = _paired_runs([40.0, 50.0], ["end"] * 2, [30.0, 20.0], ["end"] * 2)
    with pytest.raises(ParameterError, match="no run of the reference 'best-static'"):
        paired_comparison(runs, "best-static", rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match=r"no column\(s\) \['duration_s'\]"):
        paired_comparison(runs.drop(columns="duration_s"), rng=np.random.default_rng(0))
    with pytest.raises(ParameterError, match="level must be in"):
        paired_comparison(runs, level=1.0, rng=np.random.default_rng(0))


def test_parse_behaviors():
    assert parse_behaviors("mixed, random") == ("mixed", "random")
    with pytest.raises(ParameterError, match="unknown"):
        parse_behaviors("efficient,greedy")


def test_runner_outputs_and_n_jobs_determinism(navigation_setup, tmp_path):
    folder, _, _, model = navigation_setup
    model.save(tmp_path / "model.dbn")
    kw = dict(runs=2, seed=3, behaviors="random,hand-tuned,efficient,friendly", model=tmp_path / "model.dbn",
              settings={"n_belief": 64, "n_particles": 8, "horizon": 8}, max_time_s=6.0, progress=False)
    import dbnlab.decision.behaviors as B
    import dbnlab.inference.particle as PF

    compiles = []
    original_compile = PF.compile_model
    PF.compile_model = lambda m: compiles.append(m) or original_compile(m)
    try:
        t1, r1 = run_behaviors(folder, out=tmp_path / "a", n_jobs=1, **kw)
    finally:
        PF.compile_model = original_compile
    # in one process the two navigations of a behaviour share one compiled decision maker, and
    # the makers of both behaviours one compilation of the model for their belief filters
    assert [k[0] for k in B._MAKERS] == ["efficient", "friendly"]
    assert len(compiles) == 1
    (_, efficient), (_, friendly) = B._MAKERS.values()
    assert friendly.filter_slices is efficient.filter_slices
    t2, r2 = run_behaviors(folder, out=tmp_path / "b", n_jobs=2, record=False, **kw)
    cols = ["behavior", "run_id", "status", "duration_s", "aggressive_s", "n_decisions"]
    pd.testing.assert_frame_equal(r1[cols], r2[cols])
    assert list(t1["behavior"]) == ["random", "hand-tuned", "efficient", "friendly"]
    for name in ("table2.csv", "table2.md", "runs.csv", "behaviors.json"):
        assert (tmp_path / "a" / name).is_file()
    assert (r1.loc[r1.behavior == "efficient", "n_decisions"] >= 1).all()
    assert (r1.loc[r1.behavior == "random", "n_decisions"] == 0).all()
    recs = list((tmp_path / "a" / "recordings" / "efficient").glob("*.rrd"))
    assert len(recs) == 2 and all(p.stat().st_size > 0 for p in recs)
    # an identical call reads the results back instead of running
    def boom(task):
        raise AssertionError("ran again")

    original = B._run_one
    B._run_one = boom
    try:
        t3, r3 = run_behaviors(folder, out=tmp_path / "b", n_jobs=1, record=False, reuse=True, **kw)
    finally:
        B._run_one = original
    pd.testing.assert_frame_equal(r3[cols], r2[cols], check_dtype=False)
    with pytest.raises(ParameterError, match="need --model"):
        run_behaviors(folder, runs=1, seed=0, behaviors="efficient", progress=False)


def test_static_behaviours_can_run_more_navigations_on_the_same_first_worlds(navigation_setup, tmp_path):
    folder, _, _, model = navigation_setup
    model.save(tmp_path / "model.dbn")
    kw = dict(seed=5, model=tmp_path / "model.dbn", settings={"n_belief": 32, "n_particles": 8, "horizon": 6},
              max_time_s=4.0, progress=False, record=False)
    _, base = run_behaviors(folder, runs=1, behaviors="random,efficient", **kw)
    t, more = run_behaviors(folder, runs=1, static_runs=3, behaviors="random,efficient", out=tmp_path / "o", **kw)
    n_maps = base["map"].nunique()
    assert dict(zip(t["behavior"], t["runs"])) == {"random": 3 * n_maps, "efficient": n_maps}
    # the model's behaviour and the static one's first run per map meet the worlds they met before
    cols = ["behavior", "run_id", "status", "duration_s", "aggressive_s"]
    first = more[(more["behavior"] == "efficient") | (more["run"] == 0)].reset_index(drop=True)
    pd.testing.assert_frame_equal(first[cols], base[cols])
    # the further runs are other worlds
    random = more[more["behavior"] == "random"]
    assert random.groupby("map")["run"].apply(sorted).map(list).eq([[0, 1, 2]] * n_maps).all()
    meta = json.loads((tmp_path / "o" / "behaviors.json").read_text())
    assert meta["runs_per_map"] == 1 and meta["static_runs_per_map"] == 3
    with pytest.raises(ParameterError, match="static_runs"):
        run_behaviors(folder, runs=1, static_runs=0, behaviors="random", **kw)


def test_cli_passes_its_arguments(monkeypatch, tmp_path, capsys):
    from dbnlab import cli
    from dbnlab.decision import behaviors as B

    seen = {}

    def fake(maps, **kw):
        seen.update(kw, maps=maps)
        runs = pd.DataFrame({"behavior": ["random", "hand-tuned", "random", "hand-tuned"],
                             "map": ["m0", "m0", "m1", "m1"], "run": [0, 0, 0, 0],
                             "status": ["end", "end", "end", "end"], "fail_cause": [""] * 4,
                             "duration_s": [30.0, 40.0, 20.0, 25.0], "aggressive_s": [1.0] * 4,
                             "shy_s": [0.0] * 4, "min_person_distance_m": [0.5] * 4})
        return table2(runs), runs

    monkeypatch.setattr(B, "run_behaviors", fake)
    monkeypatch.setattr(B, "project_sweep_table", lambda: None)
    code = cli.main(["behaviors", "--model", "m.dbn", "--maps", "maps", "--runs", "3", "--seed", "4",
                     "--out", str(tmp_path), "--n-jobs", "1"])
    assert code == 0
    assert seen["maps"] == "maps" and seen["runs"] == 3 and seen["seed"] == 4 and seen["model"] == "m.dbn"
    assert seen["static_runs"] is None
    assert "best-static" not in seen["behaviors"] and "efficient" in seen["behaviors"]
    printed = capsys.readouterr().out
    assert "random" in printed and "against hand-tuned on the same worlds" in printed
    paired = pd.read_csv(tmp_path / "paired.csv")
    assert list(paired["behavior"]) == ["random"] and paired.loc[0, "worlds"] == 2
    assert paired.loc[0, "time_gain_pct"] == pytest.approx(100 * (1 - 50 / 65), abs=1e-4)
    cli.main(["behaviors", "--model", "m.dbn", "--maps", "maps", "--behaviors", "best-static,mixed",
              "--static-runs", "7", "--out", str(tmp_path)])
    assert seen["behaviors"] == ["best-static", "mixed"] and seen["static_runs"] == 7
    assert not (tmp_path / "paired.csv").exists()  # no hand-tuned asked for: an earlier one goes
    assert cli.main(["behaviors", "--model", "m", "--maps", "x", "--behaviors", "lazy", "--out", "o"]) == 2
    assert seen["settings"] == DecisionSettings()
    cli.main(["behaviors", "--model", "m.dbn", "--maps", "maps", "--out", str(tmp_path), "--set", "tie_z=1.5",
              "--set", "guard_start=true", "--set", 'start={"max_v": 0.3, "security_distance": 0.6}'])
    assert seen["settings"] == DecisionSettings(tie_z=1.5, guard_start=True,
                                                start={"max_v": 0.3, "security_distance": 0.6})


@pytest.mark.parametrize("argv, message", [
    (["--set", "tie_z"], "expected NAME=VALUE"),
    (["--set", "tie_z=fast"], "tie_z must be a number, got 'fast'"),
    (["--set", "n_particles=2.5"], "n_particles must be a whole number"),
    (["--set", "discount=1.5"], r"discount must be in \(0, 1\]"),
    (["--set", "guard_start=1"], "guard_start must be true or false"),
    (["--set", "thresholds=[0.5, 0.9]"], "decreasing"),
    (["--set", "start=[0.55]"], "start must map each control"),
    (["--set", "speed=1"], r"unknown decision setting\(s\) \['speed'\]"),
    (["--set", "tie_z=1", "--set", "tie_z=2"], "tie_z given twice"),
])
def test_cli_decision_settings_are_checked_before_anything_runs(monkeypatch, tmp_path, capsys, argv, message):
    from dbnlab import cli
    from dbnlab.decision import behaviors as B

    def never(*a, **kw):
        raise AssertionError("ran with bad settings")

    monkeypatch.setattr(B, "run_behaviors", never)
    out = tmp_path / "out"
    try:
        code = cli.main(["behaviors", "--model", "m.dbn", "--maps", "maps", "--out", str(out), *argv])
    except SystemExit as stop:  # argparse's own errors
        code = stop.code
    assert code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()



@pytest.mark.parametrize("thresholds, all_shared, n_jobs",
                         [((0.05, 0.02, 0.01), True, 1), ((0.9, 0.75, 0.5), False, 2)])
def test_twin_navigations_handed_over_equal_the_twin_run_apart(navigation_setup, tmp_path, thresholds,
                                                               all_shared, n_jobs):
    """efficient-no-confidence shares efficient's navigation where its rule chose alike at every
    decision and runs apart elsewhere; what is written is what running it apart writes. Low
    thresholds put every candidate in class 0, where both rules are utility alone (every
    navigation shared); the default ones on this model's random counts make them differ."""
    folder, _, _, model = navigation_setup
    model.save(tmp_path / "model.dbn")
    kw = dict(runs=2, seed=11, behaviors="efficient,efficient-no-confidence", model=tmp_path / "model.dbn",
              settings={"n_belief": 32, "n_particles": 8, "horizon": 6, "thresholds": thresholds},
              max_time_s=6.0, progress=False)
    run_behaviors(folder, out=tmp_path / "shared", n_jobs=n_jobs, **kw)
    run_behaviors(folder, out=tmp_path / "apart", share_twins=False, **kw)
    shared = json.loads((tmp_path / "shared" / "behaviors.json").read_text())["shared_navigations"]
    assert json.loads((tmp_path / "apart" / "behaviors.json").read_text())["shared_navigations"] == {}
    n = shared["efficient-no-confidence"]
    assert n == 2 if all_shared else n < 2
    for name in ("runs.csv", "table2.csv"):
        assert (tmp_path / "shared" / name).read_bytes() == (tmp_path / "apart" / name).read_bytes()
    for name in ("tracks.parquet", "decisions.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "shared" / name),
                                      pd.read_parquet(tmp_path / "apart" / name))
    folder_rec = tmp_path / "shared" / "recordings" / "efficient-no-confidence"
    assert len(list(folder_rec.glob("*.rrd"))) == 2



def test_a_process_builds_a_map_once_for_its_runs_and_again_when_the_file_changes(navigation_setup, tmp_path,
                                                                                    monkeypatch):
    """The runs of a map reuse its world (the planner grid is most of a navigation's cost on a
    large map): 3 runs x 2 behaviours on one map build its planner once (the runner's
    validation of every map, whose world the runs of this process then take), not 7 times; the
    results are those of a fresh load for every run; an edited map file is loaded again."""
    import shutil

    import dbnlab.decision.behaviors as B
    import dbnlab.navigation.world as W

    folder, _, _, _ = navigation_setup
    maps = tmp_path / "maps"
    shutil.copytree(folder, maps)
    kw = dict(runs=3, seed=4, behaviors="random,hand-tuned", max_time_s=6.0, progress=False, record=False)
    builds = []
    original = W.build_planner

    def counting(world):
        builds.append(world.name)
        return original(world)

    monkeypatch.setattr(W, "build_planner", counting)
    monkeypatch.setattr(B, "_WORLDS", {})
    _, cached = run_behaviors(maps, **kw)
    assert builds == ["tiny"]
    # the same numbers as loading the map afresh for every run
    with monkeypatch.context() as m:
        m.setattr(B, "_load_world", W.load_map)
        builds.clear()
        _, fresh = run_behaviors(maps, **kw)
    assert len(builds) == 1 + 6
    pd.testing.assert_frame_equal(cached, fresh)
    # an edited file is another world
    path = maps / "tiny.json"
    w1 = B._load_world(path)
    assert B._load_world(path) is w1
    doc = json.loads(path.read_text())
    doc["time_limit_s"] = float(doc["time_limit_s"]) + 1.0
    path.write_text(json.dumps(doc, indent=1))
    w2 = B._load_world(path)
    assert w2 is not w1 and w2.time_limit_s == w1.time_limit_s + 1.0


SPREAD_SETTINGS = {"n_belief": 20, "n_particles": 8, "horizon": 6}


def test_decision_spread_repeats_the_schedule_on_the_same_log(navigation_setup):
    from dbnlab.decision.behaviors import decision_spread
    from dbnlab.decision.controller import DDNSchedule, DecisionSettings
    from dbnlab.navigation.params import HAND_TUNED

    *_, log, model = navigation_setup
    times = [1.0, 2.0, 3.5]
    spread = decision_spread(model, log, "efficient", times=times, repeats=3,
                             rng=np.random.default_rng(5), settings=SPREAD_SETTINGS)
    controls = list(model.roots)
    assert list(spread.columns) == ["repeat", "t", "candidate", *controls, "p_fail", "utility"]
    assert len(spread) == 9 and spread["t"].tolist() == times * 3
    again = decision_spread(model, log, "efficient", times=times, repeats=3,
                            rng=np.random.default_rng(5), settings=SPREAD_SETTINGS)
    pd.testing.assert_frame_equal(spread, again)
    # repeat 1 is the schedule itself, fed the log up to each time, with the second spawned rng
    child = np.random.default_rng(5).spawn(3)[1]
    settings = DecisionSettings(**SPREAD_SETTINGS, start=dict(HAND_TUNED))
    sch = DDNSchedule(model, "efficient", settings=settings, rng=child)
    mine = spread[spread["repeat"] == 1]
    for t, (_, row) in zip(times, mine.iterrows()):
        values = sch(log[log["t"] <= t], t)
        assert row["candidate"] == sch.decisions[-1].index
        assert {c: row[c] for c in controls} == values
        assert row["p_fail"] == sch.decisions[-1].p_fail[sch.decisions[-1].index]


def test_decision_spread_summary_counts_distinct_sets():
    from dbnlab.decision.behaviors import decision_spread_summary

    spread = pd.DataFrame({
        "repeat": [0, 1, 2, 0, 1, 2], "t": [1.0, 1.0, 1.0, 2.0, 2.0, 2.0], "candidate": [4, 4, 7, 4, 4, 4],
        "max_v": [0.9, 0.9, 0.55, 0.9, 0.9, 0.9], "security_distance": [0.6, 0.6, 0.6, 0.6, 0.6, 0.6],
        "p_fail": 0.1, "utility": 0.5})
    s = decision_spread_summary(spread)
    assert s["distinct"].tolist() == [2, 1]
    assert s["modal_share"].tolist() == pytest.approx([2 / 3, 1.0])
    assert s["modal"].iloc[0] == "max_v=0.9, security_distance=0.6"
    assert decision_spread_summary(spread, controls=["security_distance"])["distinct"].tolist() == [1, 1]


@pytest.mark.parametrize("change, error, message", [
    ({"log": "empty"}, "data", "empty raw log"),
    ({"times": [2.0, 1.0]}, "param", "increasing"),
    ({"times": []}, "param", "increasing"),
    ({"repeats": 0}, "param", "repeats"),
])
def test_decision_spread_bad_input_is_named(navigation_setup, change, error, message):
    from dbnlab.decision.behaviors import decision_spread
    from dbnlab.errors import DataError

    *_, log, model = navigation_setup
    kw = {"times": [1.0], "repeats": 1, **change}
    if kw.pop("log", None) == "empty":
        log = log.iloc[:0]
    with pytest.raises(ParameterError if error == "param" else DataError, match=message):
        decision_spread(model, log, "efficient", rng=np.random.default_rng(0), settings=SPREAD_SETTINGS, **kw)
