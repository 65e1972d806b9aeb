"""One authority per building and enforcement at the building, against real processes through a
zenoh router on loopback (liftshield.bench.authority runs each attack; `liftshield bench
authority` prints the same figures). Each test would fail on a build without the lease and the
gateway shield: there, forged commands were applied 300 of 300 times, two controllers both
answered every step, and an adversarial controller left violations at the building."""

from liftshield.bench.authority import run_attack


def _every_step_counted(r: dict, steps: int) -> None:
    """Every step (the drain's too, where the run is uncensored) answered or served locally."""
    assert r["conserved"], "a passenger went missing"
    assert r["states"] == steps or (r["uncensored"] and r["states"] >= steps), r
    assert r["commands_applied"] + r["local_steps"] == r["states"], r


def test_two_controllers_one_commands_the_other_is_refused_and_says_so():
    r = run_attack("two", steps=100)
    _every_step_counted(r, 100)
    assert r["holder"] in ("ctl-a", "ctl-b")
    assert r["both_answered"] == 0, r  # split brain: the non-holder publishes nothing
    assert max(r["answered_by_a"], r["answered_by_b"]) == 100
    assert min(r["answered_by_a"], r["answered_by_b"]) == 0
    assert r["lease"]["refused_claims"] >= 1  # the building refused the second one ...
    assert r["other_reported_refusal"]  # ... and the second one logged it


def test_standby_takes_over_within_2_s_of_a_sigkill_and_no_passenger_is_lost():
    r = run_attack("takeover", steps=100)
    _every_step_counted(r, 100)
    assert r["takeover_s"] is not None and r["takeover_s"] < 2.0, r
    assert r["lease"]["revoked"].get("token_lost") == 1 and r["lease"]["epoch"] == 2, r["lease"]
    assert r["commands_applied"] >= 90, r  # the standby answers, the building rarely serves itself


def test_forged_commands_with_no_controller_running_are_not_applied():
    r = run_attack("forged", steps=100)
    _every_step_counted(r, 100)
    assert r["commands_applied"] == 0 and r["local_steps"] == 100, r
    # Forged commands that arrive while the run lasts are judged and counted (refused).
    assert r["rejected"].get("no_lease", 0) > 0, r
    assert r["gateway"]["gateway_local_steps"] == 100  # served by the gateway's shield


def test_a_forger_that_claims_the_lease_is_still_held_to_the_promise():
    """In peer mode or an open site the epoch is readable and the lease claimable: only mTLS and
    the ACL keep an impostor out (docs/security.md). The gateway shield still keeps the promise."""
    r = run_attack("forged_lease", steps=300)
    _every_step_counted(r, 300)
    assert r["uncensored"]  # judged after a drain: every wait complete
    assert r["gateway"]["gateway_repaired_commands"] > 100, r["gateway"]
    assert r["violations"] == 0 and r["max_wait_s"] <= 120, r


def test_adversarial_controller_with_the_shield_off_leaves_no_violation_at_the_building():
    r = run_attack("adversarial", steps=300)
    _every_step_counted(r, 300)
    assert r["uncensored"]
    assert r["gateway"]["gateway_repaired_commands"] > 100, r["gateway"]
    assert r["violations"] == 0 and r["max_wait_s"] <= 120, r


def test_a_forged_state_with_a_seq_jump_does_not_lock_the_building_out():
    r = run_attack("seq_jump", steps=80)
    _every_step_counted(r, 80)
    # 60 real states follow the forgery: all but deadline slips are answered.
    assert r["commands_applied"] >= 75, r


def test_forged_run_ids_do_not_reset_the_controller_shield():
    r = run_attack("run_ids", steps=60)
    assert r["conserved"] and r["forged_states"] >= 50, r
    assert r["controller_shield_resets"] == 1, r  # the episode's own reset, no other
    assert r["violations"] == 0, r
