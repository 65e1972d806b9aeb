"""Dispatchers: anything with `decide(state) -> targets` (one int floor per car) and `reset(seed)`."""

from __future__ import annotations

from .base import Dispatcher
from .collective import CollectiveDispatcher
from .etd import ETDDispatcher
from .nearest import NearestCarDispatcher
from .random import RandomDispatcher

HEURISTICS = {
    "random": RandomDispatcher,
    "nearest": NearestCarDispatcher,
    "scan": CollectiveDispatcher,
    "etd": ETDDispatcher,
}

__all__ = ["Dispatcher", "CollectiveDispatcher", "ETDDispatcher", "NearestCarDispatcher",
           "RandomDispatcher", "HEURISTICS"]
