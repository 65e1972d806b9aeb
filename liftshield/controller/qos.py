"""Quality of service of every publication (docs/protocol.md, "Quality of service").

Commands and states are the control loop: real-time priority (zenoh's highest, so a burst of
telemetry on the same link never queues ahead of them), express (sent at once, not batched), and
congestion control DROP: a put never waits on a peer whose queue is full, so a hung subscriber
(SIGSTOP, a stalled observer on `liftshield/**`) cannot stall the controller's loop for the other
buildings. A dropped command or state is never silent: the building counts every step it served
itself (`liftshield_building_fallback_steps_total`), the controller every gap in a building's
sequence numbers (`liftshield_controller_lost_states_total`). Events and metrics are telemetry:
low priority, batched, dropped under congestion (what we suppress ourselves is counted in
`*_suppressed_total`).
"""

from __future__ import annotations

import zenoh

CONTROL = dict(priority=zenoh.Priority.REAL_TIME, express=True,
               congestion_control=zenoh.CongestionControl.DROP)
TELEMETRY = dict(priority=zenoh.Priority.DATA_LOW, express=False,
                 congestion_control=zenoh.CongestionControl.DROP)


def control_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, **CONTROL)


def telemetry_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, **TELEMETRY)
