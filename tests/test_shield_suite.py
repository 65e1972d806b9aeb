"""The shield's hypothesis suite against the real simulator (docs/shield.md, S1-S6).

A stateful machine fixes one opponent at initialisation (an adversary, or a hypothesis-drawn
action script) and drives time in macro-steps, checking S1-S3 and S5 at every tick inside the
loop and S2, G3, G4, S5 from the passenger ledger as the machine's invariants
(tests/shield_harness.py), on 10x3 and 20x5. Plain properties cover the load envelope. The teeth
tests run the same machine with the 120 s rule or the fallback switched off and expect it to fail
(tests/test_falsify_teeth.py has one per switch, and breaks each invariant on purpose).
Profiles: `ci` (default) and `thorough` (--hypothesis-profile=thorough).
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule, run_state_machine_as_test

from liftshield.shield import Shield, ShieldConfig
from liftshield.shield.adversaries import ADVERSARIES, Garbage
from liftshield.sim.config import PATTERNS, BuildingConfig
from shield_harness import ENVELOPE, Drive, Scripted, envelope_config

OPPONENTS = [*ADVERSARIES, "garbage", "scripted"]
# `liftshield promote` runs this suite with the candidate model as the policy (docs/deployment.md):
# it then replaces the drawn opponent of the shielded machine and the envelope test's adversary,
# on the candidate's own shape (10x3: the only shape a shipped model has today).
CANDIDATE = os.environ.get("LIFTSHIELD_CANDIDATE")
_candidates: dict[str, object] = {}
scripts = st.lists(st.lists(st.integers(0, 9), min_size=3, max_size=3), min_size=1, max_size=12)


def make_opponent(name: str, config: BuildingConfig, script):
    if name == "scripted":
        return Scripted(script)
    if name == "garbage":
        return Garbage(config)
    if name == "candidate":
        from liftshield.controller.onnx_policy import OnnxPolicy

        key = config.model_dump_json()
        if key not in _candidates:
            _candidates[key] = OnnxPolicy(CANDIDATE, config)
        return _candidates[key].fresh()
    return ADVERSARIES[name](config)


SHAPES = [(10, 3), (20, 5)]


def shape_config(shape: tuple[int, int]) -> BuildingConfig:
    return BuildingConfig().with_shape(*shape)


def shape_marks(shape: tuple[int, int]) -> list:
    """A shape whose promise the shield itself says it does not keep (`Shield(...).promise.in_scope`
    false: 20x5 today, docs/shield.md) is an xfail naming why. Not strict: which examples
    hypothesis generates differs between environments (it shifts with what else the process has
    imported), so a generated run may or may not meet a counterexample. That the promise fails
    there is established deterministically by the falsifier's kept 20x5 cases (tests/cases, strict
    xfails in tests/test_falsify.py); the day the shape comes into scope this mark goes."""
    if CANDIDATE and shape != (10, 3):
        return [pytest.mark.skip(reason="the candidate model runs on 10x3 only")]
    promise = Shield(shape_config(shape)).promise
    if promise.in_scope:
        return []
    # Hypothesis reports two distinct failures as an ExceptionGroup of AssertionErrors.
    return [pytest.mark.xfail(strict=False, raises=(AssertionError, ExceptionGroup),
                              reason=f"{shape[0]}x{shape[1]}: out of scope: {promise.why_not}")]


class ShieldMachine(RuleBasedStateMachine):
    shield_config: ShieldConfig | None = None
    shape: tuple[int, int] = (10, 3)

    @initialize(opponent=st.sampled_from(OPPONENTS), pattern=st.sampled_from(PATTERNS),
                seed=st.integers(0, 10_000), script=scripts)
    def start(self, opponent, pattern, seed, script):
        config = shape_config(self.shape)
        if CANDIDATE and self.shield_config is None:  # the teeth machines keep their adversaries
            opponent = "candidate"
        self.drive = Drive(config, pattern, seed, make_opponent(opponent, config, script),
                           self.shield_config)

    @rule(ticks=st.integers(10, 60))
    def advance(self, ticks):
        self.drive.advance(ticks)

    # Each invariant reads the ledger (or the cars, tick by tick) and fails on a broken rule:
    # tests/test_falsify_teeth.py breaks each on purpose.
    @invariant()
    def passengers_conserved(self):
        self.drive.check_conservation()

    @invariant()
    def nobody_waits_too_long(self):
        self.drive.check_wait()

    @invariant()
    def riders_delivered_in_time(self):
        self.drive.check_ride()



class ServiceMachine(ShieldMachine):
    """The same machine with G3 (the 90 s service interval) as an invariant too. Kept apart: today's
    shield misses G3 now and then at 10x3 (KNOWN_FAILURES; the falsifier's G3 cases), so the
    thorough profile finds failures here; the CI profile's fixed examples pass."""

    @invariant()
    def floors_served_in_time(self):
        self.drive.check_service()


class ShieldMachine20x5(ShieldMachine):
    shape = (20, 5)


MACHINE_SETTINGS = dict(stateful_step_count=8, deadline=None,
                        suppress_health_check=[HealthCheck.too_slow])
# CI replays a fixed set of examples (the promise is measured, not proven: a new counterexample
# found by free exploration belongs in REGRESSIONS or KNOWN_FAILURES, not in a flaky CI run); the
# thorough profile explores freely.
CI_FIXED = settings().max_examples <= 100
# ... and only those: no example database, whose saved failures differ from one checkout to another.
FIXED = dict(derandomize=True, database=None) if CI_FIXED else {}


@pytest.mark.parametrize("machine", [pytest.param(ShieldMachine, id="10x3"),
                                     pytest.param(ShieldMachine20x5, id="20x5", marks=shape_marks((20, 5)))])
def test_suite_holds_against_adversaries(machine):
    extra = {}
    if CI_FIXED and not Shield(shape_config(machine.shape)).promise.in_scope:
        # An out-of-scope shape is an xfail: CI runs its examples but does not shrink the failure
        # they meet (shrinking it took 3 of the suite's 17 minutes); the thorough profile does.
        extra["phases"] = (Phase.explicit, Phase.reuse, Phase.generate, Phase.target)
    run_state_machine_as_test(machine, settings=settings(**FIXED, **MACHINE_SETTINGS, **extra))


@pytest.mark.skipif(CI_FIXED, reason="G3 is known not to hold on every generated example at 10x3 "
                    "(KNOWN_FAILURES below, the falsifier's open G3 cases in tests/cases), and which "
                    "examples hypothesis generates differs between environments: CI judges G3 by those "
                    "deterministic replays; the thorough profile runs this machine")
def test_service_interval_holds():
    run_state_machine_as_test(ServiceMachine, settings=settings(**FIXED, **MACHINE_SETTINGS))


class NoMaxWait(ShieldMachine):
    shield_config = ShieldConfig(enable_max_wait=False, enable_fallback=False)


class NoFallback(ShieldMachine):
    shield_config = ShieldConfig(enable_fallback=False)


@pytest.mark.parametrize("machine", [NoMaxWait, NoFallback], ids=["no-120s-rule", "no-fallback"])
def test_suite_has_teeth(machine):
    """With the 120 s rule (and the switch that backs it) or the fallback off, the same suite
    must find a passenger waiting too long."""
    teeth = settings(max_examples=60, derandomize=True, phases=[Phase.generate], **MACHINE_SETTINGS)
    with pytest.raises(AssertionError, match="S2"):
        run_state_machine_as_test(machine, settings=teeth)


@settings(**FIXED, report_multiple_bugs=False,
          phases=[Phase.explicit, Phase.reuse, Phase.generate])  # unshrunk: whole episodes are slow to shrink
@given(adversary=st.sampled_from(["candidate"] if CANDIDATE else list(ADVERSARIES)),
       pattern=st.sampled_from(list(ENVELOPE)), seed=st.integers(0, 100_000))
def _envelope_edge(shape, adversary, pattern, seed):
    config = envelope_config(pattern, shape_config(shape))
    Drive(config, pattern, seed, make_opponent(adversary, config, None)).run()


@pytest.mark.parametrize("shape", [pytest.param(sh, id=f"{sh[0]}x{sh[1]}", marks=shape_marks(sh)) for sh in SHAPES])
def test_envelope_edge_holds(shape):
    """S2, G3, G4 at the highest rate of each pattern inside the envelope (docs/shield.md),
    whole episodes, on each shape."""
    _envelope_edge(shape)


# Counterexamples met while building the shield, kept as regressions (policy, pattern, seed).
REGRESSIONS = [
    ("etd", "morning_rush", 9),  # a full car held at a committed floor it could not board at
    ("random", "morning_rush", 9),  # floor 1 up starved behind the lobby queue at morning rush
    ("random_each_step", "morning_rush", 4),  # lobby backlog left to the fallback: not draining
    ("run_away", "morning_rush", 8),
    ("hostage", "evening_rush", 6),
    ("oscillating", "evening_rush", 4),
    ("random", "evening_rush", 48),
    # The three residual counterexamples of the first fresh-seed sweeps (130 s, 124 s, 122 s), fixed
    # by committing a call to a car the policy leaves idle (docs/shield.md, G2, and Limits):
    ("always_lobby", "morning_rush", 1000),  # car idle at the lobby, then captured at floor 1
    ("decoy", "evening_rush", 1018),  # two cars parked at the top, the committed one fills up
    ("scripted:0,0,3", "evening_rush", 174),  # two cars parked at the lobby under five down calls
    # Found while fixing those (fresh seeds, shield changes in between):
    ("random", "evening_rush", 1014),  # committed car with riders 92 s aboard climbing away
    ("oscillating", "lunch_time", 1025),  # cars parked mid-shaft by targets flipping each step
    ("oscillating", "evening_rush", 2008),
    # G3 misses (92-104 s gaps), known failures until the session-5 shield: floor commitments held
    # in reserve for the floor's last able cars, and an express car serving its call's way.
    ("hostage", "morning_rush", 2),
    ("hostage", "morning_rush", 1),
    ("always_lobby", "evening_rush", 1),
    # The session-6 shield's misses on the sweep 16000..16039 (132 s, 124 s, 122 s): a car committed
    # both ways at floor 1 boarded the 6 s up call first and left the 100 s down queue; cars
    # heading away from an end of the shaft counted as able to stop there (DETOUR_FLOORS).
    ("always_lobby", "evening_rush", 16025),
    ("random", "evening_rush", 16021),
    ("oscillating", "evening_rush", 16021),
]


# Found and not fixed (strict, so the day the shield handles one this fails and it moves to
# REGRESSIONS). None left at the time of writing.
KNOWN_FAILURES: list[tuple[str, str, int]] = []


def _episode(policy, pattern, seed):
    from liftshield.policies import make_policy

    config = BuildingConfig()
    if policy.startswith("scripted:"):
        opponent = Scripted([[int(f) for f in policy.partition(":")[2].split(",")]])
    elif policy in ADVERSARIES:
        opponent = ADVERSARIES[policy](config)
    else:
        opponent = make_policy(policy, config)()
    Drive(config, pattern, seed, opponent).run()


@pytest.mark.parametrize("policy,pattern,seed", REGRESSIONS)
def test_regressions(policy, pattern, seed):
    _episode(policy, pattern, seed)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="residual counterexample, docs/shield.md")
@pytest.mark.parametrize("policy,pattern,seed", KNOWN_FAILURES)
def test_known_failures(policy, pattern, seed):
    _episode(policy, pattern, seed)


@pytest.mark.skipif(not CANDIDATE, reason="only under the promotion gate (LIFTSHIELD_CANDIDATE)")
def test_candidate_is_the_policy():
    """The gate reads this test's pass as proof that the suite drove the candidate it named."""
    policy = make_opponent("candidate", BuildingConfig(), None)
    assert str(policy.path) == CANDIDATE and len(policy.decide(Drive(BuildingConfig(), "quiet", 0, policy).state)) == 3
