"""The sweep's tables, the choices made from them and the report (dbnlab.navigation.evaluate)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from dbnlab import rawlog
from dbnlab.navigation import evaluate as E
from dbnlab.navigation.params import HAND_TUNED, PARAMETER_NAMES, all_combinations


def test_zone_stats_count_progress_time_and_aggressive_rows_per_zone():
    log = pd.DataFrame({
        "truth_zone": ["room", "room", "door", "door", "corridor"],
        "path_remaining_m": [10.0, 9.0, 8.5, 8.5, 7.0],
        "adequacy": ["good", "aggressive", "aggressive", "shy", "aggressive"],
    })
    s = E._zone_stats(log)
    # progress of a row: how much shorter the path is than at the row before (0 at the first)
    assert s["room_progress_m"] == pytest.approx(1.0)
    assert s["door_progress_m"] == pytest.approx(0.5)
    assert s["corridor_progress_m"] == pytest.approx(1.5)
    assert s["room_time_s"] == pytest.approx(2 * rawlog.TICK_S)
    assert s["corridor_time_s"] == pytest.approx(rawlog.TICK_S)
    assert (s["room_rows"], s["door_rows"], s["corridor_rows"]) == (2, 2, 1)
    assert (s["room_aggressive_rows"], s["door_aggressive_rows"], s["corridor_aggressive_rows"]) == (1, 1, 1)
    for z in ("clutter", "crowd"):
        assert (s[f"{z}_time_s"], s[f"{z}_progress_m"], s[f"{z}_rows"], s[f"{z}_aggressive_rows"]) == (0.0, 0.0, 0, 0)
    assert s["end_zone"] == "corridor"


def _run(combo, status, cause, duration, aggr, shy, end_zone, **zones):
    row = {"combo": combo, **dict(zip(PARAMETER_NAMES, map(float, all_combinations()[combo]))),
           "status": status, "fail_cause": cause, "duration_s": duration, "aggressive_pct": aggr,
           "shy_pct": shy, "end_zone": end_zone}
    for z in E.ZONES:
        t, p, a, n = zones.get(z, (0.0, 0.0, 0, 0))
        row.update({f"{z}_time_s": t, f"{z}_progress_m": p, f"{z}_aggressive_rows": a, f"{z}_rows": n})
    return row


RUNS = pd.DataFrame([
    _run(7, "end", "", 30.0, 10.0, 2.0, "room", room=(20.0, 8.0, 5, 50), door=(10.0, 1.0, 0, 25)),
    _run(7, "fail", "estop", 12.0, 40.0, 0.0, "door", room=(8.0, 4.0, 10, 20), door=(4.0, 0.5, 10, 10)),
    _run(7, "end", "", 50.0, 4.0, 6.0, "room", room=(40.0, 9.0, 0, 100), door=(10.0, 1.5, 5, 25)),
    _run(3, "fail", "timeout", 60.0, 0.0, 30.0, "room", room=(60.0, 2.0, 0, 150)),
    _run(3, "fail", "collision", 5.0, 20.0, 0.0, "room", room=(5.0, 1.0, 2, 13)),
    _run(3, "end", "", 40.0, 0.0, 10.0, "corridor", room=(30.0, 6.0, 0, 75), corridor=(10.0, 3.0, 0, 25)),
    _run(3, "fail", "estop", 20.0, 8.0, 0.0, "corridor", corridor=(20.0, 4.0, 1, 50)),
    _run(11, "fail", "time_limit", 90.0, 0.0, 50.0, "room", room=(90.0, 3.0, 0, 225)),
])


def test_sweep_tables_per_combination_against_plain_loops():
    per, _ = E.sweep_tables(RUNS)
    assert per["combo"].tolist() == [3, 7, 11]
    for _, row in per.iterrows():
        mine = [r for _, r in RUNS.iterrows() if r["combo"] == row["combo"]]
        ok = [r["duration_s"] for r in mine if r["status"] == "end"]
        assert row["runs"] == len(mine)
        assert row["success_pct"] == pytest.approx(100 * len(ok) / len(mine))
        if ok:
            assert row["mean_time_s"] == pytest.approx(sum(ok) / len(ok))
        else:
            assert np.isnan(row["mean_time_s"])
        assert row["aggressive_pct"] == pytest.approx(sum(r["aggressive_pct"] for r in mine) / len(mine))
        assert row["shy_pct"] == pytest.approx(sum(r["shy_pct"] for r in mine) / len(mine))
        for cause in rawlog.FAIL_CAUSES:
            assert row[f"fail_{cause}"] == sum(r["fail_cause"] == cause for r in mine), cause
        for name in PARAMETER_NAMES:
            assert row[name] == all_combinations()[int(row["combo"])][PARAMETER_NAMES.index(name)]
    c3 = per.set_index("combo").loc[3]
    assert (c3["success_pct"], c3["mean_time_s"]) == (25.0, 40.0)


def test_sweep_tables_per_zone_against_plain_loops():
    _, zones = E.sweep_tables(RUNS)
    assert len(zones) == 3 * len(E.ZONES)
    for _, row in zones.iterrows():
        mine = [r for _, r in RUNS.iterrows() if r["combo"] == row["combo"]]
        z = row["zone"]
        t = sum(r[f"{z}_time_s"] for r in mine)
        p = sum(r[f"{z}_progress_m"] for r in mine)
        a = sum(r[f"{z}_aggressive_rows"] for r in mine)
        n = sum(r[f"{z}_rows"] for r in mine)
        assert row["time_s"] == pytest.approx(t)
        if t > 0:
            assert row["progress_rate_mps"] == pytest.approx(p / t)
        else:
            assert np.isnan(row["progress_rate_mps"])
        if n > 0:
            assert row["aggressive_pct"] == pytest.approx(100 * a / n)
        else:
            assert np.isnan(row["aggressive_pct"])
        # failures ending in the zone; a success ending there does not count
        assert row["fails"] == sum(r["status"] == "fail" and r["end_zone"] == z for r in mine), (row["combo"], z)
        assert row["max_v"] == all_combinations()[int(row["combo"])][PARAMETER_NAMES.index("max_v")]
    z = zones.set_index(["combo", "zone"])
    assert z.loc[(3, "room"), "fails"] == 2 and z.loc[(3, "corridor"), "fails"] == 1
    assert z.loc[(7, "door"), "fails"] == 1 and z.loc[(7, "room"), "fails"] == 0


def _zone_rows(rows):
    return pd.DataFrame([{"combo": c, "zone": z, "progress_rate_mps": p, "aggressive_pct": a, "fails": f}
                         for c, z, p, a, f in rows])


def test_best_per_zone_takes_the_fastest_safe_combination_with_enough_success():
    per = pd.DataFrame({"combo": [0, 1, 2, 3], "success_pct": [100.0, 75.0, 74.9, 90.0]})
    zones = _zone_rows([
        (0, "room", 0.50, 10.0, 0), (1, "room", 0.60, 10.0, 0), (2, "room", 0.90, 0.0, 0), (3, "room", 0.60, 5.0, 0),
        (0, "door", 0.30, 0.0, 0), (1, "door", 0.40, 0.0, 1), (2, "door", 0.10, 0.0, 0), (3, "door", 0.20, 0.0, 0),
        (0, "crowd", 0.30, 0.0, 2), (1, "crowd", 0.40, 0.0, 1), (2, "crowd", 0.50, 0.0, 0), (3, "crowd", 0.20, 0.0, 3),
    ])
    best = E.best_per_zone(zones, per).set_index("zone")
    # room: combination 2 is fastest but below 75 % success; 1 and 3 tie, 3 is less aggressive
    assert best.loc["room", "combo"] == 3
    # door: combination 1 failed there
    assert best.loc["door", "combo"] == 0
    # crowd: every combination with enough success failed there
    assert "crowd" not in best.index
    assert list(best.index) == ["room", "door"]
    # exactly the threshold is enough
    assert E.best_per_zone(zones, per, min_success=90.0).set_index("zone").loc["room", "combo"] == 3
    assert E.best_per_zone(zones, per, min_success=74.9).set_index("zone").loc["room", "combo"] == 2


def test_hand_tuned_rule_is_highest_success_then_fastest_then_least_aggressive():
    per = pd.DataFrame({"combo": [0, 1, 2, 3, 4],
                        "success_pct": [90.0, 100.0, 100.0, 100.0, 95.0],
                        "mean_time_s": [10.0, 30.0, 25.0, 25.0, 12.0],
                        "aggressive_pct": [0.0, 1.0, 8.0, 3.0, 0.0]})
    assert E.choose_hand_tuned(per)["combo"] == 3
    assert E.choose_hand_tuned(per[per["combo"] != 3])["combo"] == 2
    assert E.choose_hand_tuned(per[per["combo"].isin([0, 4])])["combo"] == 4


def test_renumber_sets_the_index_in_all_combinations():
    combos = all_combinations()
    picks = [575, 0, 123]
    df = pd.DataFrame(combos[picks], columns=list(PARAMETER_NAMES)).assign(combo=-1, x=[1, 2, 3])
    out = E._renumber(df)
    assert out["combo"].tolist() == picks
    assert out["x"].tolist() == [1, 2, 3] and df["combo"].tolist() == [-1, -1, -1]


def test_validate_candidates_reruns_the_k_fastest_with_enough_success(tiny_map, monkeypatch):
    seen = []

    def fake_many(worlds, runs, factory, seed, n_jobs=1, progress=True):
        seen.append((factory.params, runs, seed))
        return pd.DataFrame({"schedule": ["s"] * 2, "status": ["end", "fail"], "fail_cause": ["", "estop"],
                             "duration_s": [20.0, 9.0], "aggressive_pct": [4.0, 6.0], "shy_pct": [0.0, 0.0]}), None

    monkeypatch.setattr(E, "simulate_many", fake_many)
    combos = all_combinations()
    per = pd.DataFrame(combos[[0, 1, 2, 3]], columns=list(PARAMETER_NAMES))
    per["success_pct"] = [100.0, 99.0, 100.0, 100.0]
    per["mean_time_s"] = [30.0, 5.0, 20.0, 20.0]
    per["aggressive_pct"] = [0.0, 0.0, 9.0, 1.0]
    out = E.validate_candidates(per, tiny_map.parent, k=2, runs=3, seed=5)
    # combination 1 is fastest but short of 100 %; 3 and 2 tie on time, 3 is less aggressive
    assert [tuple(p[n] for n in PARAMETER_NAMES) for p, _, _ in seen] == [tuple(combos[3]), tuple(combos[2])]
    assert {(r, s) for _, r, s in seen} == {(3, 5)}
    assert out["success_pct"].tolist() == [50.0, 50.0]
    assert out["mean_time_s"].tolist() == [20.0, 20.0]  # the successful run only
    assert out["aggressive_pct"].tolist() == [5.0, 5.0]
    assert out["sweep_success_pct"].tolist() == [100.0, 100.0]
    assert len(E.validate_candidates(per, tiny_map.parent, k=5, min_success=99.0)) == 4


def test_md_table_formats_parameters_counts_and_missing_values():
    df = pd.DataFrame({"max_v": [0.55, 1.2], "fail_estop": [3.0, 0.0], "runs": [10.0, 2.5],
                       "success_pct": [97.25, np.nan], "zone": ["door", "room"]})
    lines = E._md_table(df).splitlines()
    assert lines[0] == "| max_v | fail_estop | runs | success_pct | zone |"
    assert lines[1] == "|---|---|---|---|---|"
    assert lines[2] == "| 0.55 | 3 | 10 | 97.2 | door |"
    assert lines[3] == "| 1.2 | 0 | 2.5 |  | room |"


def _write_docs(out, per, zones, compare=None):
    out.mkdir()
    per.to_csv(out / "sweep.csv", index=False)
    zones.to_csv(out / "sweep_zones.csv", index=False)
    (out / "sweep_meta.json").write_text(json.dumps({"command": "sweep cmd", "maps": 2, "runs": 1}))
    if compare is not None:
        compare.to_csv(out / "compare.csv", index=False)
        (out / "compare_meta.json").write_text(json.dumps({"command": "compare cmd", "maps": 1, "runs": 2}))


def test_report_states_the_sweep_and_the_schedules_numbers(tmp_path):
    combos = all_combinations()
    per = pd.DataFrame(combos[[0, 1, 2, 3, 4]], columns=list(PARAMETER_NAMES))
    per.insert(0, "combo", [0, 1, 2, 3, 4])
    per["runs"] = 4
    per["success_pct"] = [95.0, 100.0, 5.0, 50.0, 100.0]
    per["mean_time_s"] = [20.0, 30.0, 90.0, 40.0, 25.0]
    per["aggressive_pct"] = [1.0, 6.0, 0.0, 2.0, 9.0]
    per["shy_pct"] = 0.0
    for cause in rawlog.FAIL_CAUSES:
        per[f"fail_{cause}"] = 0
    zones = pd.DataFrame([{"combo": c, **{n: per.loc[c, n] for n in PARAMETER_NAMES}, "zone": "room",
                           "progress_rate_mps": 0.1 * (c + 1), "fails": 0, "aggressive_pct": 1.0, "time_s": 10.0}
                          for c in range(5)])
    cmp_runs = pd.DataFrame({"schedule": ["hand-tuned", "hand-tuned", "oracle", "oracle"],
                             "status": ["end", "end", "end", "fail"], "fail_cause": ["", "", "", "estop"],
                             "duration_s": [40.0, 60.0, 30.0, 5.0], "aggressive_pct": [1.0, 1.0, 2.0, 2.0],
                             "shy_pct": [0.0, 0.0, 0.0, 0.0]})
    _write_docs(tmp_path / "docs", per, zones, cmp_runs)
    text = E.write_report(tmp_path / "docs").read_text()
    assert "Success ranges from **5 %** to **100 %**; 3 combinations reach ≥ 95 %, 1 are at ≤ 5 %." in text

    def p(c):
        return ", ".join(f"{n}={v:g}" for n, v in zip(PARAMETER_NAMES, combos[c]))

    assert f"- fastest: {p(0)} — 20.0 s, aggressive 1.0 %;" in text
    assert f"- friendliest: {p(0)} — 20.0 s, aggressive 1.0 %;" in text
    assert "- the same combination." in text
    # highest success (1 and 4), then the faster
    assert f"Fastest of the combinations with the highest sweep success: {p(4)} — success 100.0 %, mean time 25.0 s" in text
    table = text.split("## Schedules on the test maps")[1]
    # oracle: 30 s against the hand-tuned 50 s (successful runs only)
    lines = table.splitlines()
    head = next(line for line in lines if line.startswith("| schedule |"))
    assert head == ("| schedule | runs | success_pct | mean_time_s | std_time_s | aggressive_pct | shy_pct | "
                    + " | ".join(f"fail_{c}" for c in rawlog.FAIL_CAUSES) + " | time_vs_hand_tuned_pct |")
    assert "| hand-tuned | 2 | 100.0 | 50.0 | 14.1 | 1.0 | 0.0 | 0 | 0 | 0 | 0 | 0 | 0.0 |" in lines
    assert "| oracle | 2 | 50.0 | 30.0 |  | 2.0 | 0.0 | 0 | 1 | 0 | 0 | 0 | -40.0 |" in lines


def test_report_names_different_fastest_and_friendliest(tmp_path):
    combos = all_combinations()
    per = pd.DataFrame(combos[[0, 1]], columns=list(PARAMETER_NAMES))
    per.insert(0, "combo", [0, 1])
    per["runs"] = 4
    per["success_pct"] = [100.0, 96.0]
    per["mean_time_s"] = [20.0, 30.0]
    per["aggressive_pct"] = [9.0, 2.0]
    per["shy_pct"] = 0.0
    for cause in rawlog.FAIL_CAUSES:
        per[f"fail_{cause}"] = 0
    zones = pd.DataFrame([{"combo": c, **{n: per.loc[c, n] for n in PARAMETER_NAMES}, "zone": "room",
                           "progress_rate_mps": 0.1, "fails": 0, "aggressive_pct": 1.0, "time_s": 10.0}
                          for c in range(2)])
    _write_docs(tmp_path / "docs", per, zones)
    text = E.write_report(tmp_path / "docs").read_text()
    assert "no static combination is both the fastest and the friendliest" in text
    assert "Schedules on the test maps" not in text
    assert "2 combinations reach ≥ 95 %, 0 are at ≤ 5 %" in text


def test_sweep_runs_each_combination_on_each_map_with_the_map_seed(tmp_path, corridor_doc):
    from dbnlab.navigation.schedules import StaticSchedule
    from dbnlab.navigation.sim import simulate_run
    from dbnlab.navigation.world import load_maps

    maps = tmp_path / "maps"
    maps.mkdir()
    person = {"waypoints": [[7.0, 1.2], [2.0, 1.8]], "speed": 0.8}
    for name in ("a", "b"):
        (maps / f"{name}.json").write_text(json.dumps(corridor_doc(name=name, people=[person], time_limit_s=25)))
    combos = all_combinations()
    keep = [HAND_TUNED, dict(zip(PARAMETER_NAMES, combos[-1]))]
    keys = {tuple(float(p[n]) for n in PARAMETER_NAMES) for p in keep}
    skip = {tuple(map(float, r)) for r in combos} - keys
    runs = E.sweep(maps, seed=4, runs=2, skip=skip, progress=False)
    assert len(runs) == 2 * 2 * 2
    worlds = load_maps(maps)
    seeds = np.random.SeedSequence(4).spawn(4)
    for _, row in runs.iterrows():
        params = {n: float(row[n]) for n in PARAMETER_NAMES}
        assert tuple(params.values()) in keys
        assert row["combo"] == [tuple(map(float, c)) for c in combos].index(tuple(params.values()))
    got = runs.sort_values(["combo", "map"], kind="stable")
    for (_combo, name), d in got.groupby(["combo", "map"]):
        w = [x for x in worlds if x.name == name][0]
        wi = worlds.index(w)
        params = {n: float(d[n].iloc[0]) for n in PARAMETER_NAMES}
        for r in range(2):
            log, summary = simulate_run(w, StaticSchedule(params), rng=np.random.default_rng(seeds[wi * 2 + r]))
            assert d["duration_s"].iloc[r] == summary["duration_s"]
            assert d["corridor_progress_m"].iloc[r] == pytest.approx(E._zone_stats(log)["corridor_progress_m"])


def test_extend_runs_only_the_new_combinations_and_keeps_the_old_rows(tmp_path, monkeypatch):
    combos = all_combinations()
    new = {5, 400}
    kept = [c for c in range(len(combos)) if c not in new]
    per = pd.DataFrame(combos[kept], columns=list(PARAMETER_NAMES))
    per.insert(0, "combo", kept)
    per = per.assign(runs=1, success_pct=100.0, mean_time_s=[30.0 + c % 7 for c in kept], aggressive_pct=1.0,
                     shy_pct=0.0, **{f"fail_{c}": 0 for c in rawlog.FAIL_CAUSES})
    zones = pd.concat([per[["combo", *PARAMETER_NAMES]].assign(zone=z, progress_rate_mps=0.5, fails=0,
                                                                aggressive_pct=4.0, time_s=10.0 * (z == "room"))
                       for z in E.ZONES], ignore_index=True)
    out = tmp_path / "docs"
    out.mkdir()
    per.to_csv(out / "sweep.csv", index=False)
    zones.to_csv(out / "sweep_zones.csv", index=False)
    seen = {}

    def fake_sweep(maps, *, seed, n_jobs, runs, n_maps, skip):
        seen["skip"] = skip
        return pd.DataFrame([_run(c, "fail", "estop", 9.0, 50.0, 0.0, "door", door=(4.0, 1.0, 5, 10))
                             for c in sorted(new)]).assign(map="m")

    monkeypatch.setattr(E, "sweep", fake_sweep)
    monkeypatch.setattr(E, "plot_sweep", lambda *a, **k: None)
    assert E.main(["sweep", "--train", str(tmp_path), "--extend", "--out", str(out)]) == 0
    assert seen["skip"] == {tuple(map(float, combos[c])) for c in range(len(combos)) if c not in new}
    merged = pd.read_csv(out / "sweep.csv")
    assert merged["combo"].tolist() == list(range(len(combos)))
    for c in range(len(combos)):
        assert tuple(merged.loc[c, list(PARAMETER_NAMES)]) == tuple(combos[c])
    assert merged.loc[5, "success_pct"] == 0.0 and merged.loc[5, "fail_estop"] == 1
    assert merged.loc[6, "success_pct"] == 100.0 and merged.loc[6, "mean_time_s"] == 30.0 + 6 % 7
    z = pd.read_csv(out / "sweep_zones.csv")
    assert len(z) == len(combos) * len(E.ZONES)
    assert z[["zone", "combo"]].equals(z[["zone", "combo"]].sort_values(["zone", "combo"]).reset_index(drop=True))
    door = z[(z["zone"] == "door")].set_index("combo")
    assert door.loc[400, "fails"] == 1 and door.loc[401, "fails"] == 0
    assert json.loads((out / "sweep_meta.json").read_text())["maps"] == 1
    assert (out / "sweep.md").exists()
