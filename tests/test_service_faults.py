"""A faulted building over real zenoh sessions on loopback (in one process): car modes, fire
recall and overridden commands reported by the building, the degraded promise by the controller."""

import json
import queue
import time

from liftshield.controller.building_node import BuildingNode, BuildingOptions
from liftshield.controller.controller_node import ControllerNode
from liftshield.controller.policy_source import PolicySource
from liftshield.sim.config import BuildingConfig
from tests.test_service import sessions  # noqa: F401 - the fixture: peers on loopback

CONFIG = BuildingConfig()


def test_a_faulted_building_reports_car_modes_overrides_and_the_promise_over_zenoh(sessions):
    from liftshield.sim.faults import FaultEvent, FaultSchedule
    controller_session, building_session = sessions(), sessions()
    events: queue.Queue = queue.Queue()
    # Both sides' events, heard where both reach: the building's own session (local delivery)
    # and the controller's (connected to it).
    building_session.declare_subscriber("liftshield/fz/events", lambda s: events.put(s.payload.to_bytes()))
    node = ControllerNode(controller_session, PolicySource("etd"), ["fz"])
    worker = node.start()
    faults = FaultSchedule(events=(FaultEvent(kind="stuck", car=1, start_s=10, duration_s=20),
                                   FaultEvent(kind="fire_recall", start_s=50, duration_s=10)))
    opts = BuildingOptions(building_id="fz", steps=40, speed=None, deadline_s=5.0,
                           wait_controller_s=10.0)
    building = BuildingNode(building_session, CONFIG, opts, faults=faults)
    try:
        records = building.run()
        status = node.status(node.buildings["fz"])
    finally:
        node.stop()
        worker.join(5)
    assert records[0]["conserved"] and building.applied == 40
    # stuck 5..14 (10 steps of car 1), recall 25..29 (5 steps of all three cars)
    assert building.overridden_car_steps == 10 + 3 * 5
    time.sleep(0.2)
    got = []
    while not events.empty():
        got.append(json.loads(events.get()))
    modes = [(e["detail"]["car"], e["detail"]["mode"]) for e in got if e["event"] == "car_mode"]
    assert modes[:2] == [(1, "stuck"), (1, "normal")] and (0, "fire_recall") in modes
    recall = [e["detail"]["active"] for e in got if e["event"] == "fire_recall"]
    assert recall == [True, False]
    promise = [e["detail"] for e in got if e["event"] == "promise" and e["source"] == "controller"]
    assert promise[0]["cars_in_service"] == 2 and promise[0]["max_wait_s"] == 184
    assert any(p["suspended"] and p["fire_recall"] for p in promise)
    assert status["promise_now"]["cars_in_service"] == 3 and not status["promise_now"]["suspended"]
