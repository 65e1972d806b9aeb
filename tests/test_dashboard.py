"""The dashboard without a browser: what it reads from zenoh (every message through the protocol's
parsers, bounded), what it sends (nothing), its event streams (bounded, slow clients dropped),
"try it" (validated, capped, equal to `run_episode`) and its HTTP surface (4xx with a message)."""

import asyncio
import json
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

import pytest

from liftshield.controller import protocol as P
from liftshield.controller.policy_source import PolicySource
from liftshield.controller.session import free_port
from liftshield.dashboard import hub as H
from liftshield.dashboard.app import DashboardMetrics, create_app
from liftshield.dashboard.live import Intake, Live
from liftshield.dashboard.trial import TrialRefused, TrialRequest, Trials
from liftshield.sim.building import Building
from liftshield.sim.config import BuildingConfig
from liftshield.sim.evaluate import run_episode


# -- the live reader --------------------------------------------------------------------------

class _Handle:
    def undeclare(self):
        pass


class RecordingSession:
    """Records every zenoh call the reader makes (names only)."""

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        def call(*args, **kwargs):
            self.calls.append(name)
            return self if name == "liveliness" else _Handle()
        return call

    def get(self, *args, **kwargs):
        self.calls.append("get")
        return []


def test_the_live_reader_only_subscribes_and_asks():
    """Read-only on the live service: subscribers, a liveliness subscriber, status queries —
    no publisher, put, token or queryable (anything else would fail this test)."""
    session = RecordingSession()
    live = Live(session, status_every_s=0.05)
    time.sleep(0.2)
    live.close()
    assert set(session.calls) == {"declare_subscriber", "liveliness", "get"}, session.calls


def _state(building_id="A", seq=1, run="r1", config=None, **change) -> bytes:
    config = config or BuildingConfig()
    state = P.state_to_payload(Building(config).reset(0))
    state.update(change)
    return json.dumps({"schema_version": 1, "kind": "state", "building_id": building_id,
                       "run_id": run, "seq": seq, "episode": 0, "seed": 0, "deadline_ms": 500.0,
                       "config": config.model_dump(mode="json"), "state": state}).encode()


def _event(event, detail, building_id="A", source="controller", seq=5) -> bytes:
    return P.encode(P.EventMsg(building_id=building_id, source=source, event=event, seq=seq,
                               detail=detail))


@pytest.fixture
def live():
    reader = Live(RecordingSession(), max_buildings=2, status_every_s=3600)
    yield reader
    reader.close()


def test_every_message_passes_the_protocol_checks_before_it_is_shown(live):
    live.handle("state", "A", _state(seq=2))
    bad = {
        "oversized": ("refused", "A", P.MAX_PAYLOAD_BYTES + 1),
        "malformed": ("state", "A", b"{not json"),
        "schema": ("state", "A", _state().replace(b'"schema_version": 1', b'"schema_version": 2')),
        "building_id": ("state", "A", _state(building_id="B")),
        "out_of_range": ("state", "A", _state(seq=3, waiting=[10**6] * 10)),
        "invalid": ("state", "A", _state(seq=3, hall_up=[False] * 9)),  # shape vs its config
        "stale": ("state", "A", _state(seq=2)),
    }
    for reason, (kind, bid, raw) in bad.items():
        with pytest.raises(P.Rejected) as r:
            live.handle(kind, bid, raw)
        assert r.value.reason == reason, (reason, r.value)
    b = live.buildings["A"]
    assert b.seq == 2 and b.state["waiting"] == [0] * 10  # the bad ones changed nothing
    live.handle("state", "A", _state(seq=1, run="r2"))  # a restarted building: its new run
    assert (b.run_id, b.seq) == ("r2", 1)


def test_at_most_max_buildings_are_kept(live):
    live.handle("state", "A", _state("A"))
    live.handle("state", "B", _state("B"))
    with pytest.raises(P.Rejected) as r:
        live.handle("state", "C", _state("C"))
    assert r.value.reason == "too_many_buildings" and set(live.buildings) == {"A", "B"}


def test_events_set_the_mode_and_interventions_land_on_their_car(live):
    live.handle("state", "A", _state())
    now = time.monotonic()
    b = live.buildings["A"]
    assert b.mode(now) == "policy"
    record = {"rule": "max_wait", "car": 2, "proposed": 9, "applied": 0, "reason": "call 0 up waited 40 s",
              "time_s": 80.0}
    junk = [{"car": "two"}, {"car": 99}, "not a record", {"car": True}]
    live.handle("events", "A", _event("interventions", {"records": [record, *junk]}))
    assert [(r["car"], r["rule"], r["source"]) for r in b.interventions] == [(2, "max_wait",
                                                                              "controller shield")]
    live.handle("events", "A", _event("gateway_repair", {"records": [{**record, "car": 0}]},
                                      source="building"))
    assert b.interventions[0]["source"] == "gateway shield" and b.intervention_count == 2
    live.handle("events", "A", _event("mode_change", {"mode": "fallback", "was": "policy"}))
    assert b.mode(now) == "fallback"
    live.handle("events", "A", _event("fallback", {"reason": "timeout"}, source="building"))
    assert b.mode(now) == "local control" and b.local_reason == "timeout"
    live.handle("events", "A", _event("control_returned", {}, source="building"))
    assert b.mode(now) == "fallback"
    # An event this dashboard does not know (a later protocol's) is listed by name, not refused.
    live.handle("events", "A", _event("rollback", {"to": "v3"}))
    assert b.events[0]["event"] == "rollback" and "v3" in b.events[0]["detail"]
    assert live.building_frame("A")["intervention_log"][0]["car"] == 0


def test_metrics_figures_are_kept_bounded_and_cleaned(live):
    msg = P.MetricsMsg(building_id="A", traffic="quiet", episode=0, seed=0, step=10, final=False,
                       figures={"avg_wait_s": 3.5, "p95_wait_s": 9.0, "max_wait_s": 12.0,
                                "violations": 0, "wait_hist": [3, 1] + [0] * 12,
                                "spawned": "many", "extra": {"deep": [1] * 10}})
    live.handle("metrics", "A", P.encode(msg))
    b = live.buildings["A"]
    assert b.figures == {"avg_wait_s": 3.5, "p95_wait_s": 9.0, "max_wait_s": 12.0, "violations": 0,
                         "wait_hist": [3, 1] + [0] * 12}
    assert list(b.history)[-1]["p95"] == 9.0


def test_local_control_follows_the_counters_when_events_are_lost(live):
    def metrics(step, applied, local):
        return P.encode(P.MetricsMsg(building_id="A", traffic="quiet", episode=0, seed=0, step=step,
                                     final=False, figures={"commands_applied": applied,
                                                           "local_fallback_steps": local}))
    live.handle("state", "A", _state())
    b = live.buildings["A"]
    live.handle("metrics", "A", metrics(10, 10, 0))
    live.handle("metrics", "A", metrics(20, 10, 10))  # the `fallback` events never came
    assert b.mode(time.monotonic()) == "local control"
    live.handle("metrics", "A", metrics(30, 20, 10))  # nor `control_returned`
    assert b.mode(time.monotonic()) == "policy"


def test_the_intake_is_bounded_in_bytes_and_the_newest_state_wins():
    intake = Intake(max_bytes=1000, max_buildings=1)
    for i in range(5):
        intake.offer_state("A", b"x" * (100 + i))
    intake.offer("events", "A", b"e" * 500)
    intake.offer("events", "A", b"e" * 500)  # does not fit: dropped, counted
    items = intake.take(0)
    assert [(k, len(raw)) for k, _, raw in items] == [("events", 500), ("state", 104)]
    assert intake.dropped == {"events": 1} and intake.superseded == 4 and intake.bytes == 0
    intake.offer_state("A", b"1")
    intake.offer_state("B", b"1")
    intake.offer_state("C", b"1")  # beyond twice max_buildings waiting
    assert intake.dropped["state"] == 1


# -- event streams ------------------------------------------------------------------------------

def test_a_slow_client_is_dropped_and_counted_and_clients_are_capped():
    async def scenario():
        versions = {"v": 0}
        hub = H.Hub(lambda topic: (versions["v"], lambda: {"v": versions["v"], "pad": "x" * 100}),
                    max_clients=2, tick_s=0.01)
        hub.start()
        slow, fast = hub.connect("site"), hub.connect("site")
        with pytest.raises(H.TooManyClients):
            hub.connect("site")
        got = []
        for v in range(1, 3 * H.QUEUE_FRAMES):
            versions["v"] = v
            await asyncio.sleep(0.02)
            while fast.frames:
                got.append(await fast.next())
        await hub.stop()
        return hub, slow, fast, got

    hub, slow, fast, got = asyncio.run(scenario())
    assert slow.dropped and slow not in hub.clients and hub.dropped == 1 and hub.refused == 1
    assert not fast.dropped and len(got) > H.QUEUE_FRAMES + 1  # the reader kept up, past the bound
    assert json.loads(got[-1][len(b"data: "):])["v"] == 3 * H.QUEUE_FRAMES - 1


# -- try it -------------------------------------------------------------------------------------

def _finish(trial, timeout=60.0):
    until = time.monotonic() + timeout
    while not trial.done:
        assert time.monotonic() < until
        time.sleep(0.02)
    assert trial.error == ""
    return trial.frame()


def test_a_race_meets_the_same_passengers_and_ends_as_run_episode_does():
    trials = Trials()
    req = TrialRequest(lanes=[{"policy": "etd"}, {"policy": "random", "shield": False}],
                       traffic="lunch_time", seed=12, steps=80, speed="max")
    frame = _finish(trials.start(req))
    config = BuildingConfig()
    for lane, (policy, shield) in zip(frame["lanes"], [("etd", True), ("random", False)]):
        want, _ = run_episode(config, "lunch_time", 12, PolicySource(policy, shield=shield)
                              .make(config)[1], steps=80)
        assert lane["final"] == want.__dict__, policy
    a, b = frame["lanes"]
    assert a["final"]["spawned"] == b["final"]["spawned"]  # the same passengers


def test_an_adversary_under_the_shield_is_repaired_and_shown_per_car():
    frame = _finish(Trials().start(TrialRequest(lanes=[{"policy": "adversarial"}], steps=60,
                                                speed="max", traffic="morning_rush")))
    lane = frame["lanes"][0]
    assert lane["figures"]["interventions"] > 0 and lane["interventions"]
    assert all(0 <= r["car"] < 3 and r["rule"] and r["reason"] for r in lane["interventions"])


def test_running_trials_are_capped_and_a_paced_one_can_be_stopped():
    trials = Trials(max_running=1)
    slow = trials.start(TrialRequest(lanes=[{"policy": "nearest"}], steps=1200, speed=1))
    with pytest.raises(TrialRefused) as r:
        trials.start(TrialRequest(lanes=[{"policy": "nearest"}], steps=10))
    assert r.value.status == 429 and "at most 1" in str(r.value)
    slow.stop()
    frame = _finish(slow, 5)
    assert frame["stopped"] and frame["step"] < 1200 and frame["lanes"][0]["final"] is None


# -- HTTP ---------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def server():
    import uvicorn

    port = free_port()
    metrics = DashboardMetrics()
    app = create_app(None, Trials(max_running=1, metrics=metrics), metrics,
                     ["127.0.0.1", "localhost"], max_clients=4)
    srv = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning",
                                        lifespan="on"))
    thread = threading.Thread(target=srv.run, daemon=True)
    thread.start()
    until = time.monotonic() + 10
    while not srv.started:
        assert time.monotonic() < until
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    srv.should_exit = True
    thread.join(10)


def _call(url, body=None, headers=None, method=None):
    data = body if body is None or isinstance(body, bytes) else json.dumps(body).encode()
    h = {"Content-Type": "application/json"} if data is not None else {}
    req = urllib.request.Request(url, data=data, headers={**h, **(headers or {})}, method=method)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as err:
        return err.code, err.read(), dict(err.headers)


@pytest.mark.parametrize("body, headers, status, says", [
    ({"lanes": [{"policy": "etd"}], "steps": 5}, None, 422, "steps"),
    ({"lanes": [{"policy": "magic"}]}, None, 422, "lanes.0.policy"),
    ({"lanes": []}, None, 422, "lanes"),
    ({"lanes": [{"policy": "etd"}], "speed": 1e9}, None, 422, "speed"),
    ({"lanes": [{"policy": "etd"}], "seed": 1_000_000}, None, 422, "seed"),  # a training seed
    ({"lanes": [{"policy": "etd"}], "shield_bypass": True}, None, 422, "shield_bypass"),
    (b"lanes=etd", {"Content-Type": "application/x-www-form-urlencoded"}, 415, "JSON"),
    (b"{" + b" " * 5000 + b"}", None, 413, "limit"),
    ({"lanes": [{"policy": "etd"}]}, {"Origin": "http://evil.example"}, 403, "cross-origin"),
])
def test_a_bad_trial_request_is_a_4xx_with_a_clear_message(server, body, headers, status, says):
    code, raw, _ = _call(server + "/api/trials", body, headers)
    assert code == status and says in json.loads(raw)["error"], (code, raw)


def test_the_server_answers_only_its_own_host_and_sends_a_strict_csp(server):
    code, raw, headers = _call(server + "/")
    assert code == 200 and b"/static/site.js" in raw
    assert "script-src 'self'" in headers["content-security-policy"]
    assert "http" not in raw.decode().replace("http-equiv", "")  # nothing fetched from elsewhere
    code, _, _ = _call(server + "/", headers={"Host": "rebound.example"})  # DNS rebinding
    assert code == 400
    code, raw, _ = _call(server + "/api/trials/nope")
    assert code == 404 and b"error" in raw
    code, _, _ = _call(server + "/building/bad%2Fid")
    assert code == 404


def test_a_trial_runs_over_http_and_its_stream_ends_with_the_final_frame(server):
    code, raw, _ = _call(server + "/api/trials", {"lanes": [{"policy": "nearest"}, {"policy": "scan"}],
                                                  "steps": 40, "speed": "max", "seed": 3})
    assert code == 201, raw
    tid = json.loads(raw)["id"]
    until = time.monotonic() + 30
    while True:
        frame = json.loads(_call(server + f"/api/trials/{tid}")[1])
        if frame["done"]:
            break
        assert time.monotonic() < until
        time.sleep(0.05)
    assert [lane["final"]["spawned"] for lane in frame["lanes"]] == [frame["lanes"][0]["final"]["spawned"]] * 2
    with urllib.request.urlopen(server + f"/events/trial/{tid}", timeout=10) as r:
        assert r.headers["content-type"].startswith("text/event-stream")
        line = r.readline()
    assert json.loads(line[len(b"data: "):])["done"] is True


def _dashboard(*args):
    return subprocess.run([sys.executable, "-m", "liftshield.cli", "dashboard", *args],
                          capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("args, says", [
    ([], "--connect"),
    (["--no-live", "--port", "0"], "--port"),
    (["--no-live", "--connect", "tcp/127.0.0.1:1"], "--no-live"),
    (["--no-live", "--max-trials", "0"], "--max-trials"),
])
def test_usage_errors_exit_2_in_one_line(args, says):
    proc = _dashboard(*args)
    assert proc.returncode == 2 and says in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_a_taken_port_is_refused_in_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        proc = _dashboard("--no-live", "--port", str(s.getsockname()[1]))
    assert proc.returncode == 2 and "cannot bind" in proc.stderr, proc.stderr
