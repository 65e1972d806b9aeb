"""The falsifier (liftshield/falsify): its kept counterexamples replayed exactly, and the search
itself on a short budget. Case files: tests/cases/*.json (against the default shield) and
tests/cases/teeth/*.json (the teeth tests', tests/test_falsify_teeth.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from liftshield.errors import UsageError
from liftshield.falsify.case import Case, load_case, write_case
from liftshield.falsify.judge import Outcome, run_case, run_drained
from liftshield.falsify.scenarios import SCENARIOS, build, standard_config
from liftshield.falsify.search import SPACE, CrossEntropy, decode, fallback_alone, search
from liftshield.shield import ShieldConfig
from liftshield.shield.adversaries import FAMILIES
from liftshield.sim.building import Building
from liftshield.sim.dispatch.nearest import nearest_car_targets
from liftshield.sim.metrics import passenger_waits

CASES = Path(__file__).with_name("cases")
# The short search's budget: 12 episodes per shape under the `ci` profile, 200 under `thorough`.
PER_SHAPE = 12 if settings().max_examples <= 100 else 200
KEPT = sorted(CASES.glob("*.json"))


def _replay_params():
    out = []
    for p in KEPT:
        case = load_case(p)
        marks = []
        if case.status == "open":  # fails today: flips (strict) when the shield keeps it
            marks.append(pytest.mark.xfail(strict=True, raises=AssertionError,
                                           reason=f"open counterexample: {case.note}"))
        out.append(pytest.param(p, marks=marks, id=p.stem))
    return out


def _replay(path: Path) -> Outcome:
    return run_case(load_case(path))


@pytest.fixture(scope="module")
def replayed(request) -> dict[Path, Outcome]:
    """Every kept case the session selected, replayed once, on two processes (the two tests
    below read the same replay; the suite's longest part, run serially, was twice as long)."""
    paths = sorted({item.callspec.params["path"] for item in request.session.items
                    if item.originalname in ("test_kept_case_holds", "test_open_case_replays_its_figures")})
    with ProcessPoolExecutor(2) as pool:
        return dict(zip(paths, pool.map(_replay, paths)))


@pytest.mark.parametrize("path", _replay_params())
def test_kept_case_holds(path, replayed):
    """Every kept counterexample, replayed: the promise must hold (open ones are strict xfails)."""
    out = replayed[path]
    assert out.ok, f"{load_case(path).key()}: " + "; ".join(out.broken())


@pytest.mark.parametrize("path", [pytest.param(p, id=p.stem) for p in KEPT])
def test_open_case_replays_its_figures(path, replayed):
    """An open case reproduces the figures it was found with, exactly (same shield, same seed):
    the replay is the counterexample, not a look-alike. A fixed case is exempt (its figures were
    the old shield's)."""
    case = load_case(path)
    if case.status != "open":
        pytest.skip("fixed: its recorded figures were the shield's before the fix")
    found = {k: v for k, v in case.found.items() if k in Outcome.__dataclass_fields__}
    now = {k: v for k, v in replayed[path].figures().items() if k in found}
    assert now == found


# Cases found by a comparison sweep on a seed judged once as fresh (a baseline policy on the sweep's
# own arrivals), not by the search: their seeds lie in the sweeps' ranges by construction.
SWEEP_FINDS = {("baseline", 55638)}  # shielded ETD, evening, session 28's fresh 55600..55799


def test_every_case_file_is_complete():
    for p in [*KEPT, *sorted((CASES / "teeth").glob("*.json"))]:
        case = load_case(p)
        assert case.found and case.note, f"{p.name}: a kept case says what it found and why it is kept"
        assert case.seed >= 10_000_000 or (case.family, case.seed) in SWEEP_FINDS, \
            f"{p.name}: seed {case.seed} inside the tuning/evaluation ranges"


def test_search_short_budget_replays_its_counterexamples(tmp_path):
    """The search on both shapes, short budget: it spends exactly its episodes, and every
    counterexample it reports, written as a file and read back, replays to the same figures."""
    written = []
    reports = search([(10, 3), (20, 5)], budget_episodes=2 * PER_SHAPE, budget_s=3600, population=6,
                     on_counterexample=lambda c, o: written.append(write_case(c, tmp_path)))
    assert [r.episodes for r in reports] == [PER_SHAPE, PER_SHAPE]
    assert [r.shape for r in reports] == [(10, 3), (20, 5)]
    assert reports[0].seeds == (500_000_000, 500_000_000 + PER_SHAPE - 1)
    assert reports[1].seeds[0] == reports[0].seeds[1] + 1  # fresh seeds, never reused
    assert len(written) == sum(len(r.counterexamples) for r in reports)
    for r in reports:
        assert len(r.best_score) == -(-PER_SHAPE // 6)  # generations of six
        assert r.worst[1] is not None and r.worst[0] == r.worst[1].found["max_wait_s"]
        assert all(o.max_wait_s <= r.worst[0] for _c, o in r.counterexamples)
    for p in written:
        case = load_case(p)
        again = run_case(case).figures()
        ref = case.found.pop("fallback_alone")  # the reference run, below
        assert again == case.found, p.name
        alone = run_case(fallback_alone(case), shielded=False)
        assert [b[:2] for b in alone.broken()] == ref["broken"] and alone.max_wait_s == ref["max_wait_s"]
        assert case.note.startswith("; ".join(run_case(case).broken()))
        assert not Outcome(**{**{k: v for k, v in again.items() if k != "score"},
                              "limits": tuple(again["limits"])}).ok


def test_search_stops_on_its_time_budget():
    reports = search([(10, 3)], budget_episodes=10_000, budget_s=0.5, population=2)
    assert 2 <= reports[0].episodes < 100


def test_a_panel_draws_the_same_episodes_whatever_the_shield():
    """`--panel`: nothing is learnt from the scores, so a shield with its wait rule off (which
    scores very differently) is judged on the very episodes the default shield was; the search
    itself follows the scores and drifts apart."""
    kw = dict(budget_episodes=16, budget_s=600, population=4, seed_base=900_000_000)
    on = search([(10, 3)], adaptive=False, **kw)[0]
    off = search([(10, 3)], adaptive=False, shield={"enable_max_wait": False}, **kw)[0]
    assert len(on.drawn) == 16 and on.drawn == off.drawn
    assert on.worst[0] != off.worst[0]  # the shields did differ on them
    adaptive = search([(10, 3)], shield={"enable_max_wait": False}, **kw)[0]
    assert adaptive.drawn[:4] == off.drawn[:4] and adaptive.drawn != off.drawn


def test_cross_entropy_climbs():
    """The optimiser alone on a known objective (score = closeness of the first parameter of one
    family to 0.9 in one scenario): the distributions must move there."""
    rng = np.random.default_rng(1)
    cem = CrossEntropy(rng)
    target_f, target_s = "turn_at_floors", "bursts"
    for _ in range(30):
        pop = cem.draw(40)
        cem.tell(pop, [(m.family == target_f) + (m.scenario == target_s) - abs(m.u[0] - 0.9) for m in pop])
    assert cem.families.names[int(np.argmax(cem.families.p))] == target_f
    assert cem.scenarios.names[int(np.argmax(cem.scenarios.p))] == target_s
    assert abs(cem.params[target_f].mean[0] - 0.9) < 0.1


def test_decode_stays_in_range():
    for fam, spec in SPACE.items():
        for u in (np.zeros(len(spec)), np.ones(len(spec)), np.full(len(spec), 2.0)):
            for (lo, hi, kind), v in zip(spec.values(), decode(spec, u).values()):
                assert lo <= v <= hi and (kind != "int" or isinstance(v, int)), fam


class _LateCaller:
    """Keeps every car at the top during the episode, then runs nearest-car (in the drain)."""

    def __init__(self, steps):
        self.steps, self.t = steps, 0

    def reset(self, seed=0):
        self.t = 0

    def decide(self, state):
        self.t += 1
        return [state.n_floors - 1] * len(state.cars) if state.step < self.steps else nearest_car_targets(state)


def test_drain_counts_the_wait_past_the_episode_end():
    """A passenger arriving 40 s before the end boards only after it: the drained judge counts
    the whole wait, the episode-end metric only the part before the end (the censoring of issue 9)."""
    config = standard_config(10, 3)
    end = config.episode_steps
    log = {end - 20: [(0, 5)]}
    b = Building(config, "quiet", log)
    out = run_drained(b, 0, _LateCaller(end), ShieldConfig())
    assert out.complete and out.drained_steps > 0
    censored = Building(config, "quiet", log)
    state, policy = censored.reset(0), _LateCaller(end)
    for _ in range(end):
        censored.step(policy.decide(state))
        state = censored.state()
    assert passenger_waits(censored).max() == 40.0
    assert out.max_wait_s > 40.0 + 2 * 9  # the drive down from the top comes on top
    assert "floor 0 up" in out.where and out.spawned == 1


def test_drain_is_bounded():
    """A policy that never serves: the drain stops at its bound, the passenger counts as still
    waiting with the wait so far, the case as incomplete."""
    config = standard_config(10, 3)
    b = Building(config, "quiet", {10: [(0, 5)]})
    out = run_drained(b, 0, _LateCaller(10**9), ShieldConfig())
    assert not out.complete and "still waiting" in out.where
    assert out.violations == 1 and out.max_wait_s > 600


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_scenarios_are_seeded_and_valid(scenario):
    config = standard_config(20, 5)
    params = decode(SCENARIOS[scenario], np.full(len(SCENARIOS[scenario]), 0.7))
    a = build(scenario, params, config, 10_000_001)
    b = build(scenario, params, config, 10_000_001)
    assert a == b
    cfg, pattern, log = a
    if log is not None:
        assert all(0 <= t < cfg.episode_steps for t in log)
        assert all(0 <= o < 20 and 0 <= d < 20 and o != d for arr in log.values() for o, d in arr)
        n = sum(map(len, log.values()))
        assert 0 < n < 1.6 * cfg.traffic.rate("morning_rush") * cfg.episode_steps  # no overload


@pytest.mark.parametrize("family", list(FAMILIES))
def test_families_deterministic_and_checked(family):
    case = Case(family, {}, "pattern", {"pattern": 1, "scale": 0.9}, 10_000_002, (10, 3))
    assert run_case(case) == run_case(case)
    with pytest.raises(ValueError, match="unknown parameter"):
        FAMILIES[family](standard_config(), None, nonsense=1)


def test_case_file_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(UsageError, match="malformed JSON"):
        load_case(bad)
    bad.write_text(json.dumps({"family": "nope", "params": {}, "scenario": "day", "scenario_params": {},
                               "seed": 1}))
    with pytest.raises(UsageError, match="unknown family"):
        load_case(bad)
    bad.write_text(json.dumps({"family": "fixed", "params": {"name": "hostage"}, "scenario": "day",
                               "scenario_params": {}, "seed": 1, "extra": 2}))
    with pytest.raises(UsageError, match="expected the fields"):
        load_case(bad)
    good = replace(Case("fixed", {"name": "hostage"}, "day", {"scale": 1.0}, 10_000_003), shape=(20, 5))
    assert load_case(write_case(good, tmp_path)) == good


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_a_rate_scale_thins_every_scenario_and_replays_exactly(scenario, tmp_path):
    config = standard_config(20, 5)
    params = decode(SCENARIOS[scenario], np.full(len(SCENARIOS[scenario]), 0.7))

    def arrivals(rate_scale):
        cfg, pattern, log = build(scenario, params, config, 10_000_004, rate_scale)
        if log is not None:
            return sum(map(len, log.values()))
        b = Building(cfg, pattern, None)
        b.reset(10_000_004)
        for _ in range(cfg.episode_steps):
            b.step([0] * cfg.n_elevators)
        return len(b.passengers)

    full, half = arrivals(1.0), arrivals(0.5)
    assert 0.3 * full < half < 0.7 * full
    case = Case("fixed", {"name": "hostage"}, scenario, params, 10_000_004, (20, 5), rate_scale=0.5)
    again = load_case(write_case(case, tmp_path))
    assert again == case and again.rate_scale == 0.5
    assert run_case(again).figures() == run_case(case).figures()
    # Cases at the standard rates keep the form they were written in (no rate_scale field).
    assert "rate_scale" not in replace(case, rate_scale=1.0).to_json()
    bad = tmp_path / "bad.json"
    bad.write_text(case.to_json().replace('"rate_scale": 0.5', '"rate_scale": true'))
    with pytest.raises(UsageError, match="rate_scale"):
        load_case(bad)



@pytest.mark.parametrize("shield,msg", [({"fallback_plan": "bogus"}, "case: shield: fallback_plan"),
                                        ({"no_such": 1}, "case: shield: no_such")])
def test_a_case_with_a_shield_this_version_lacks_is_refused_in_one_line(tmp_path, shield, msg):
    """A case file written by another version (an option or a value this shield lacks) is a
    usage error naming the field, not a traceback in the replay."""
    case = Case("fixed", {"name": "hostage"}, "pattern", {"pattern": 0}, 10_000_004, (10, 3))
    bad = tmp_path / "bad.json"
    bad.write_text(replace(case, shield=shield).to_json())
    with pytest.raises(UsageError, match=msg):
        load_case(bad)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "liftshield.cli", "falsify", *args],
                          capture_output=True, text=True, timeout=120)


def test_cli_runs_and_reports(tmp_path):
    r = _cli("--budget-episodes", "3", "--population", "3", "--n-floors", "10", "--n-elevators", "3",
             "--out", str(tmp_path / "cases"), "--set", "enable_fallback=false",
             "--set", "fallback_plan=nearest")
    assert r.returncode == 0, r.stderr
    assert "10x3: 3 episodes" in r.stdout and "worst wait" in r.stdout and "counterexamples:" in r.stdout


@pytest.mark.parametrize("args,msg", [
    (["--n-floors", "10"], "--n-floors and --n-elevators go together"),
    (["--budget-episodes", "0"], "--budget-episodes"),
    (["--seed-base", "1000"], "--seed-base"),
    (["--set", "no_such=1"], "--set"),
    (["--set", "hold_steps=x"], "--set hold_steps"),
    (["--set", "fallback_plan=bogus"], "--set fallback_plan"),  # a Literal field: parsed, not called
    (["--rate-scale", "0"], "--rate-scale"),
    (["--rate-scale", "5"], "--rate-scale"),
])
def test_cli_usage_errors(args, msg):
    r = _cli(*args)
    assert r.returncode == 2 and msg in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_search_finds_what_a_disabled_rule_lets_through():
    """The falsifier has teeth: with rule 2 and the fallback off, a short search at 10x3 finds
    passengers over 120 s (today's shield, with both on: 1 episode of 3,000 at 10x3)."""
    reports = search([(10, 3)], budget_episodes=12, budget_s=600, population=6,
                     shield={"enable_max_wait": False, "enable_fallback": False})
    assert any(o.violations for _c, o in reports[0].counterexamples)
    assert reports[0].worst[0] > 120


def test_the_search_draws_fault_schedules_when_asked_and_replays_them_exactly():
    """Faults are an optional dimension: with them each case carries its fault scenario, judged
    against the promise as it stood, and replays to the same figures; without them the search
    draws exactly what it drew before (default runs stay comparable)."""
    from liftshield.falsify.case import Case
    from liftshield.falsify.judge import run_case
    from liftshield.falsify.search import CrossEntropy, search

    plain = CrossEntropy(np.random.default_rng([7, 10, 3])).draw(5)
    again = CrossEntropy(np.random.default_rng([7, 10, 3]), faults=False).draw(5)
    assert [(m.family, list(m.u), m.scenario, list(m.v), m.w) for m in plain] == \
        [(m.family, list(m.u), m.scenario, list(m.v), m.w) for m in again]
    reports = search([(10, 3)], budget_episodes=4, budget_s=600, population=4, faults=True)
    case = reports[0].worst[1]
    assert case.faults and case.faults["events"][0]["kind"]
    replayed = Case.from_dict(json.loads(case.to_json()))
    assert replayed.faults == case.faults
    assert run_case(replayed).figures() == run_case(case).figures()


def test_a_passenger_a_fire_recall_refused_is_not_judged_as_still_waiting():
    """Found by the first `falsify --faults` run: a refused passenger (their call cancelled by
    the recall) was read as still waiting at the end of the drain, a 586 s 'wait' the search then
    climbed. A refusal ends the wait, and suspended waits are not judged."""
    from liftshield.falsify.case import Case
    from liftshield.falsify.judge import run_case

    case = Case("fixed", {"name": "decoy"}, "day", {"scale": 0.884}, 500000013, (10, 3),
                faults={"events": [{"kind": "fire_recall", "start_s": 96.0, "duration_s": 145.0}]})
    out = run_case(case)
    assert out.ok and out.max_wait_s < 200 and "still waiting" not in out.where, out


def test_a_candidate_policy_is_the_only_one_run_and_its_cases_replay(tmp_path):
    """`falsify --policy` (the promotion gate's check): every episode runs the candidate, shielded,
    over drawn scenarios; an unshielded always-top candidate breaks the promise, so the search
    must find it, and each case replays to its figures; a case whose ONNX file changed is refused."""
    import shutil

    model = tmp_path / "m.onnx"
    shutil.copy(Path(__file__).resolve().parents[1] / "models" / "default.onnx", model)
    shutil.copy(Path(__file__).resolve().parents[1] / "models" / "default.manifest.json",
                tmp_path / "m.manifest.json")
    reports = search([(10, 3)], budget_episodes=4, budget_s=600, population=4, policy=str(model))
    cases = [r.worst[1] for r in reports]
    assert all(c.family == "candidate" and c.params["policy"] == str(model) for c in cases)
    case = cases[0]
    assert run_case(load_case(write_case(case, tmp_path))).figures() == {
        k: v for k, v in case.found.items() if k != "fallback_alone"}
    model.write_bytes(model.read_bytes() + b"\0")
    with pytest.raises(UsageError, match="sha256 differs"):
        load_case(tmp_path / f"{case.key()}.json")
    # Teeth: the always-top adversary as the candidate with the shield's rules off is caught.
    bad = search([(10, 3)], budget_episodes=6, budget_s=600, population=6, policy="adversarial:always_top",
                 shield={"enable_max_wait": False, "enable_fallback": False})
    assert bad[0].counterexamples and all(c.family == "candidate" for c, _o in bad[0].counterexamples)


def test_refresh_names_a_fixed_case_that_breaks_again_and_leaves_it(tmp_path, monkeypatch):
    """`refresh --fixed` replays fixed cases too: one the shield breaks again is named (a
    regression to judge), and its file is left as it was; without the flag it is not replayed."""
    from liftshield.falsify import refresh as refresh_mod
    src = next(p for p in KEPT if load_case(p).status == "fixed" and load_case(p).shape == (10, 3))
    dst = tmp_path / src.name
    dst.write_text(src.read_text())
    broken = Outcome(130.0, 40.0, 50.0, 1, 0, False, 100, 10, True, "floor 1 up", (120.0, 212.0, 90.0))
    monkeypatch.setattr(refresh_mod, "run_case", lambda case: broken)
    assert refresh_mod.refresh(tmp_path, "test") == []
    lines = refresh_mod.refresh(tmp_path, "test", fixed=True)
    assert lines == [f"{src.name}: fixed, BROKEN again: {'; '.join(broken.broken())}"]
    assert dst.read_text() == src.read_text()


def test_refresh_of_a_case_still_open_keeps_its_fallback_alone_figures(tmp_path, monkeypatch):
    """An open case that still breaks gets today's figures in `found`, and keeps what the search
    recorded of nearest-car alone on its arrivals (`fallback_alone`: no shield change moves it)."""
    from liftshield.falsify import refresh as refresh_mod
    src = next(p for p in KEPT if load_case(p).status == "open" and "fallback_alone" in load_case(p).found)
    dst = tmp_path / src.name
    dst.write_text(src.read_text())
    broken = Outcome(130.0, 40.0, 50.0, 1, 0, False, 100, 10, True, "floor 1 up", (120.0, 212.0, 90.0))
    monkeypatch.setattr(refresh_mod, "run_case", lambda case: broken)
    assert refresh_mod.refresh(tmp_path, "test")[0].startswith(f"{src.name}: still open")
    found = load_case(dst).found
    assert found["max_wait_s"] == 130.0
    assert found["fallback_alone"] == load_case(src).found["fallback_alone"]


def test_refresh_check_sets_an_option_on_every_case(tmp_path, monkeypatch):
    """`refresh --check --set KEY=VALUE` replays each case with the override on top of its own
    `shield` (how an option's kept-case figures in docs/shield.md are rerun); a bad value is a
    usage error."""
    from liftshield.falsify import refresh as refresh_mod
    src = next(p for p in KEPT if load_case(p).shape == (10, 3))
    (tmp_path / src.name).write_text(src.read_text())
    seen = []
    ok = Outcome(80.0, 40.0, 50.0, 0, 0, False, 100, 10, True, "floor 1 up", (120.0, 212.0, 90.0))
    monkeypatch.setattr(refresh_mod, "run_case", lambda case, shielded=True: seen.append(case.shield) or ok)
    assert refresh_mod.main([str(tmp_path), "--check", "--set", "fallback_plan=best"]) == 0
    assert seen == [{**load_case(src).shield, "fallback_plan": "best"}]
    with pytest.raises(SystemExit) as exit_:
        refresh_mod.main([str(tmp_path), "--check", "--set", "fallback_plan=bogus"])
    assert exit_.value.code == 2


def test_refresh_check_replays_every_case_and_writes_nothing(tmp_path, monkeypatch):
    """`refresh --check`: each case replayed whatever its status, the broken ones named and
    counted, no file touched (the crosswise figures: one shield's finds replayed against another)."""
    from liftshield.falsify import refresh as refresh_mod
    fixed = next(p for p in KEPT if load_case(p).status == "fixed" and load_case(p).shape == (10, 3))
    for src in (fixed, *[p for p in KEPT if load_case(p).status == "open"][:1]):
        (tmp_path / src.name).write_text(src.read_text())
    before = {p.name: p.read_text() for p in tmp_path.glob("*.json")}
    broken = Outcome(130.0, 40.0, 50.0, 1, 0, False, 100, 10, True, "floor 1 up", (120.0, 212.0, 90.0))
    monkeypatch.setattr(refresh_mod, "run_case", lambda case, shielded=True: broken)
    lines = refresh_mod.check(tmp_path)
    assert lines[-1] == f"broken {len(before)} of {len(before)}"
    assert all("BROKEN" in line for line in lines[:-1]) and len(lines) == len(before) + 1
    assert {p.name: p.read_text() for p in tmp_path.glob("*.json")} == before


def test_refresh_check_puts_a_heuristic_in_place_of_the_opponent_and_reads_the_modes(tmp_path):
    """`refresh --check --policy NAME [--unshielded] --modes`: the same arrivals under a
    heuristic, shielded or alone (the fallback-alone figure the search records), and how much of
    the worst wait the shield spent in fallback mode."""
    from liftshield.falsify import refresh as refresh_mod
    src = next(p for p in KEPT if load_case(p).family != "baseline" and load_case(p).shape == (10, 3))
    (tmp_path / src.name).write_text(src.read_text())
    case = load_case(src)
    alone = run_case(replace(case, family="baseline", params={"name": "nearest"}), shielded=False)
    line = refresh_mod.check(tmp_path, "nearest", shielded=False)[0]
    assert f"wait {alone.max_wait_s:.0f} s" in line and "fallback mode" not in line
    line = refresh_mod.check(tmp_path, modes=True)[0]
    words = line.split("worst wait in fallback mode ")[1].split()  # "N of its M steps"
    in_fallback, steps = int(words[0]), int(words[3])
    assert 0 <= in_fallback <= steps
    assert steps * standard_config(*case.shape).step_s == run_case(case).max_wait_s  # the worst wait's steps
    bad = subprocess.run([sys.executable, "-m", "liftshield.falsify.refresh", str(tmp_path), "--modes"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "go with --check" in bad.stderr
