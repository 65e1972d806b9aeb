"""Monitoring: Prometheus metrics (one registry per process, served on --metrics-port) and
structured logs (one JSON object a line with --log-format json)."""

from __future__ import annotations

import json
import logging
import sys
import threading
import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

from ..errors import UsageError

LATENCY_BUCKETS = (50e-6, 100e-6, 200e-6, 500e-6, 1e-3, 2e-3, 5e-3, 10e-3, 50e-3, 0.2, 1.0)


class _JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {"ts": round(record.created, 3), "level": record.levelname.lower(),
               "logger": record.name, "msg": record.getMessage()}
        out.update(getattr(record, "fields", {}))
        return json.dumps(out, default=str)


class _TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        fields = " ".join(f"{k}={v}" for k, v in getattr(record, "fields", {}).items())
        stamp = time.strftime("%H:%M:%S", time.localtime(record.created))
        return f"{stamp} {record.levelname.lower():<7} {record.name}: {record.getMessage()} {fields}".rstrip()


def make_logger(name: str, fmt: str = "text", level: str = "info") -> logging.Logger:
    if fmt not in ("text", "json"):
        raise UsageError(f"--log-format: expected text or json, got {fmt!r}")
    logger = logging.getLogger(f"liftshield.{name}")
    logger.handlers.clear()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_JsonFormatter() if fmt == "json" else _TextFormatter())
    logger.addHandler(handler)
    logger.setLevel(level.upper())
    logger.propagate = False
    return logger


def log(logger: logging.Logger, level: int, msg: str, **fields) -> None:
    logger.log(level, msg, extra={"fields": fields})


def serve(registry: CollectorRegistry, port: int | None, addr: str = "127.0.0.1") -> None:
    if port is None:
        return
    if not 0 < port < 65536:
        raise UsageError(f"--metrics-port must lie in 1..65535, got {port}")
    try:
        start_http_server(port, addr=addr, registry=registry)
    except OSError as err:
        raise UsageError(f"--metrics-port {port} on {addr}: {err.strerror or err}") from None


class Throttle:
    """At most `burst` passes per key, refilled at `per_s` a second; `allow(key)` returns the
    number suppressed since the key's last pass (to say in the line that passes), or None to stay
    quiet. A flood of rejections costs a counter increment, not a log line and an event each."""

    def __init__(self, per_s: float = 1.0, burst: int = 5, max_keys: int = 1024):
        self.per_s, self.burst, self.max_keys = per_s, burst, max_keys
        self._keys: dict = {}  # key -> [tokens, last refill, suppressed]
        self._lock = threading.Lock()
        self.suppressed = 0  # in total (mirrored in Prometheus by the caller)

    def allow(self, key) -> int | None:
        now = time.monotonic()
        with self._lock:
            k = self._keys.get(key)
            if k is None:
                if len(self._keys) >= self.max_keys:  # keys are bounded too: forget the oldest
                    self._keys.pop(next(iter(self._keys)))
                k = self._keys[key] = [float(self.burst), now, 0]
            k[0] = min(self.burst, k[0] + (now - k[1]) * self.per_s)
            k[1] = now
            if k[0] >= 1.0:
                k[0] -= 1.0
                quiet, k[2] = k[2], 0
                return quiet
            k[2] += 1
            self.suppressed += 1
            return None


class ControllerMetrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.decision = Histogram("liftshield_controller_decision_seconds",
                                  "state received -> command published", buckets=LATENCY_BUCKETS,
                                  registry=r)
        self.commands = Counter("liftshield_controller_commands_total", "commands published",
                                ["building"], registry=r)
        self.interventions = Counter("liftshield_controller_interventions_total",
                                     "shield interventions", ["building", "rule"], registry=r)
        self.shield_fallback = Counter("liftshield_controller_shield_fallback_steps_total",
                                       "steps the shield spent in fallback mode",
                                       ["building"], registry=r)
        self.shield_plain = Counter("liftshield_controller_shield_plain_steps_total",
                                    "fallback steps its plan ran alone, the shield's drives of "
                                    "committed cars dropped (20 x 5)", ["building"], registry=r)
        self.mode = Gauge("liftshield_controller_fallback_mode",
                          "1 while the red-flag monitor holds a building in fallback mode",
                          ["building"], registry=r)
        self.rejected = Counter("liftshield_controller_rejected_total", "messages refused",
                                ["reason"], registry=r)
        self.superseded = Counter("liftshield_controller_superseded_total",
                                  "valid states replaced by a newer valid one before a decision",
                                  registry=r)
        self.dropped = Counter("liftshield_controller_dropped_total",
                               "messages dropped unread: inbox full (states, queries)", ["what"],
                               registry=r)
        self.lost = Counter("liftshield_controller_lost_states_total",
                            "states never received: gaps in a building's sequence numbers",
                            registry=r)
        self.suppressed = Counter("liftshield_controller_suppressed_total",
                                  "log lines and events not written (rate limit)", ["what"],
                                  registry=r)
        self.pending_bytes = Gauge("liftshield_controller_inbox_bytes",
                                   "bytes of states waiting for a decision", registry=r)
        self.building_model = Gauge("liftshield_controller_building_model_info",
                                    "the model each building is served by (value 1)",
                                    ["building", "model_id"], registry=r)
        self.policy_errors = Counter("liftshield_controller_policy_errors_total",
                                     "policy raised or returned nothing usable", ["building"],
                                     registry=r)
        self.model = Gauge("liftshield_controller_model_info", "the loaded model (value 1)",
                           ["model_id"], registry=r)
        self.buildings = Gauge("liftshield_controller_buildings", "buildings served", registry=r)


class BuildingMetrics:
    def __init__(self):
        r = self.registry = CollectorRegistry()
        self.round_trip = Histogram("liftshield_building_round_trip_seconds",
                                    "state published -> its command received",
                                    buckets=LATENCY_BUCKETS, registry=r)
        self.commands = Counter("liftshield_building_commands_applied_total",
                                "controller commands applied", registry=r)
        self.fallback = Counter("liftshield_building_fallback_steps_total",
                                "steps the building served itself (gateway shield fallback)", ["reason"], registry=r)
        self.mode = Gauge("liftshield_building_local_control",
                          "1 while the building serves itself (no usable controller)", registry=r)
        self.rejected = Counter("liftshield_building_rejected_total", "commands refused",
                                ["reason"], registry=r)
        self.suppressed = Counter("liftshield_building_suppressed_total",
                                  "log lines and events not written (rate limit)", registry=r)
        self.dropped = Counter("liftshield_building_dropped_total",
                               "commands dropped unread: inbox full (bytes or count)", registry=r)
        self.interventions = Counter("liftshield_building_interventions_total",
                                     "shield interventions the controller reported", registry=r)
        self.wait = Gauge("liftshield_building_wait_seconds", "rolling wait over recent passengers",
                          ["stat"], registry=r)
        self.starvation = Gauge("liftshield_building_starvation", "passengers over 60 s this episode",
                                registry=r)
        self.violations = Gauge("liftshield_building_violations", "passengers over 120 s this episode",
                                registry=r)
        self.model = Gauge("liftshield_building_controller_model_info",
                           "model id the last applied command named (value 1)", ["model_id"],
                           registry=r)
