"""Bounds on every number that describes a building or crosses the wire: the one table.

`BuildingConfig` (sim/config.py) and every wire message (controller/protocol.py) take their
`le=`/`ge=` from here; docs/protocol.md lists them. They are physical where a physical limit
exists, and chosen so that the cost of one decision (observation, ETD, the shield's forward model,
which rebuilds a passenger per waiting count and per rider) is set by the building's shape and
these constants, never by a value inside a message: at the bounds a default building (10 floors,
3 cars) decides in under 0.1 s (tests/test_attacks_input.py measures it).
"""

# -- the building (BuildingConfig and the snapshot) ------------------------------------------------
MAX_FLOORS = 200
MAX_CARS = 64
MAX_CAPACITY = 100  # riders per car (the largest passenger cars carry ~80)
# Passengers waiting at one floor: a landing of ~60 m2 at 4 people per m2.
MAX_WAITING_PER_FLOOR = 250
# Kiosk registrations at one floor and direction in one step (cumulative counts may grow no faster);
# they set the arrival rates the shield's forward model replays.
MAX_ARRIVALS_PER_FLOOR_STEP = 25
MAX_RATE = 5.0  # configured arrivals per step, whole building (morning rush is 0.45)
MIN_STEP_S, MAX_STEP_S = 0.1, 60.0  # seconds a step lasts
MIN_SPEED = 0.01  # floors per step: at most 100 ticks per floor
MAX_DWELL_STEPS = 100
MAX_EPISODE_STEPS = 10_000_000  # 231 days at 2 s a step
MAX_DAY_PHASES = 64

# -- the wire ----------------------------------------------------------------------------------
MAX_STEP = 1_000_000_000  # steps within an episode (63 years at 2 s)
MAX_TIME_S = MAX_STEP * MAX_STEP_S  # building clock and waits, seconds
MAX_COUNT = 2 ** 53 - 1  # seq, cumulative registrations: exact in every JSON reader
MAX_EPISODE = 1_000_000_000
MAX_SEED = 2 ** 63 - 1
MAX_DEADLINE_MS = 60_000.0
MAX_DECISION_US = 3.6e9  # an hour
MAX_INTERVENTIONS = 10_000  # shield repairs reported in one command
MAX_PAYLOAD_BYTES = 128 * 1024  # the largest building (200 floors, 64 cars) sends ~100 KB
MAX_EVENT_BYTES = 16 * 1024
