"""Runtime assurance: a filter from (snapshot, proposed targets) to safe targets, with typed
intervention records. Imports only liftshield.sim: no I/O, no torch, no zenoh."""

from .config import ShieldConfig, make_shield_config, ride_bound_s
from .dispatcher import ShieldedDispatcher
from .mask import safe_actions
from .promise import Promise, derive_promise, standard_rates
from .records import Decision, Intervention
from .shield import Shield

__all__ = ["Shield", "ShieldConfig", "Decision", "Intervention", "ShieldedDispatcher", "safe_actions",
           "make_shield_config", "ride_bound_s", "Promise", "derive_promise", "standard_rates"]
