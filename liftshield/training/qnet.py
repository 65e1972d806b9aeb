"""The cars' Q-networks as one batched module: car i has its own weights (independent DQN, as
in the chapter), but all cars run in one matmul per layer instead of n small forward passes.

Input (batch, n_cars, obs_dim) float32 -> Q-values (batch, n_cars, n_floors): the action of a
car is its target floor. The same layout is what the ONNX file takes and returns.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class CarsLinear(nn.Module):
    """n_cars independent linear layers: (n, B, in) -> (n, B, out)."""

    def __init__(self, n_cars: int, d_in: int, d_out: int):
        super().__init__()
        bound = 1.0 / math.sqrt(d_in)  # nn.Linear's default init, per car
        self.weight = nn.Parameter(torch.empty(n_cars, d_in, d_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n_cars, 1, d_out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.matmul(x, self.weight) + self.bias


class CarsQNet(nn.Module):
    def __init__(self, n_cars: int, obs_dim: int, n_actions: int, hidden: int = 128,
                 dueling: bool = False):
        super().__init__()
        self.n_cars, self.obs_dim, self.n_actions, self.dueling = n_cars, obs_dim, n_actions, dueling
        self.l1 = CarsLinear(n_cars, obs_dim, hidden)
        self.l2 = CarsLinear(n_cars, hidden, hidden)
        self.head = CarsLinear(n_cars, hidden, n_actions)
        self.value = CarsLinear(n_cars, hidden, 1) if dueling else None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.transpose(0, 1)  # (n, B, D)
        x = torch.relu(self.l1(x))
        x = torch.relu(self.l2(x))
        q = self.head(x)
        if self.value is not None:
            q = self.value(x) + q - q.mean(dim=2, keepdim=True)
        return q.transpose(0, 1)  # (B, n, A)
