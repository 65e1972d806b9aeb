"""Ablations of the training recipe: each variant trained with the same seed and budget, exported,
and evaluated on the evaluation seeds (shield off and on) through the ONNX runner. Prints a
markdown table and writes OUT/ablations.json; docs/training.md quotes its figures.

    python -m liftshield.training.ablate --episodes 200 --eval-episodes 20 --out runs/ablations
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ..sim.config import PATTERNS, BuildingConfig
from . import checkpoint
from .config import preset
from .dqn import Trainer
from .export import export
from .results import evaluate_model

# Rows are relative to the recipe they were run against, so each override list is explicit and
# reruns what the table reports. V1 is the recipe before observation layout v2 (DAgger, margin 0.8,
# validation on 5 seeds per pattern); most of its rows ran against the recipe before DAgger joined
# it (the first batch also validated on 3 seeds per pattern).
V1 = {"obs_version": 1, "margin": 0.8, "dagger": True, "validate_episodes": 5}
ROLLOUT = {"teacher": "rollout", "demo_episodes": 80, "margin": 0.8}  # 80: ~25 ms a teacher step
OLD = {**V1, "update_every": 2, "batch_size": 64}  # the update cadence before that change
PRE = {**OLD, "dagger": False, "validate_episodes": 3}
PRE5 = {**OLD, "dagger": False}
VARIANTS = {  # name -> (preset, overrides)
    "best (the default preset)": ("best", {}),
    "v2, rollout teacher (80 demos, margin 0.8)": ("best", ROLLOUT),
    "v2, DAgger": ("best", {"dagger": True}),
    "v2, margin 0.8": ("best", {"margin": 0.8}),
    "v2, imitation only (no DQN episodes)": ("best", {"episodes": 0}),
    "v1 recipe (the default before layout v2)": ("best", V1),
    "v1, update every 2, batch 64 (DAgger)": ("best", OLD),
    "v1, margin weight 0.3": ("best", {**OLD, "margin_weight": 0.3}),
    "no DAgger": ("best", PRE),
    "no DAgger, imitation only (no DQN episodes)": ("best", {**PRE, "episodes": 0}),
    "no DAgger, n-step 1": ("best", {**PRE, "n_step": 1}),
    "no DAgger, no double DQN": ("best", {**PRE, "double_dqn": False}),
    "no DAgger, no margin loss (ETD prefill + TD only)": ("best", {**PRE, "margin_weight": 0.0}),
    "no DAgger, dueling": ("best", {**PRE, "dueling": True}),
    "no DAgger, shield in the loop": ("best", {**PRE, "shield_in_loop": True}),
    "no DAgger, shield in the loop + safe-action mask": (
        "best", {**PRE, "shield_in_loop": True, "safe_action_mask": True}),
    "no warm start (double 3-step DQN from scratch)": (
        "best", {**PRE, "demo_episodes": 0, "pretrain_steps": 0, "eps_start": 1.0, "eps_decay": 0.98}),
    "no DAgger, 400 demos, 15k pretraining steps": (
        "best", {**PRE5, "demo_episodes": 400, "replay_size": 200_000, "pretrain_steps": 15_000}),
    "no DAgger, update every 4, batch 128": ("best", {**V1, "dagger": False}),
    "no DAgger, lr 1e-4": ("best", {**PRE5, "lr": 1e-4}),
    "seed (the chapter)": ("seed", {}),
}


def run_variant(name: str, episodes: int, eval_episodes: int, out: Path) -> dict:
    base, overrides = VARIANTS[name]
    cfg = preset(base, **{"episodes": episodes, **overrides})
    d = variant_dir(out, name)
    trainer = Trainer(cfg, BuildingConfig())
    t0 = time.perf_counter()
    summary = trainer.train(d, save=lambda t: checkpoint.save(t, d / "checkpoint.pt"))
    wall = time.perf_counter() - t0
    export(d / "checkpoint.pt", d / "model.onnx")
    return {"variant": name, "episodes": cfg.episodes, "wall_s": wall,
            "steps_per_s": summary["steps_per_s"], "validation": trainer.best_score,
            **evaluate_row(d / "model.onnx", eval_episodes)}


def variant_dir(out: Path, name: str) -> Path:
    return out / "".join(ch if ch.isalnum() else "_" for ch in name)[:40]


def evaluate_row(model: Path, eval_episodes: int) -> dict:
    records = evaluate_model(model, eval_episodes, heuristics=False)
    waits = {(r["traffic"], r["shield"]): r["avg_wait_s"] for r in records}
    return {"avg_wait_s": {f"{p}/{s}": w for (p, s), w in waits.items()},
            "violations": sum(r["violations_total"] for r in records if r["shield"] == "on")}


def table(rows: list[dict], heuristics: dict) -> str:
    head = "| variant | episodes | wall s | " + " | ".join(f"{p} off / on" for p in PATTERNS) + " | mean on |"
    lines = [head, "|" + "---|" * (4 + len(PATTERNS))]
    for r in rows:
        w = r["avg_wait_s"]
        on = [w.get(f"{p}/on", w[f"{p}/off"]) for p in PATTERNS]
        cells = [f"{w[f'{p}/off']:.2f} / {o:.2f}" for p, o in zip(PATTERNS, on)]
        lines.append(f"| {r['variant']} | {r['episodes']} | {r['wall_s']:.0f} | " + " | ".join(cells)
                     + f" | {sum(on) / len(on):.2f} |")
    for name, w in heuristics.items():
        vals = [w[p] for p in PATTERNS]
        lines.append(f"| {name} (heuristic) | - | - | " + " | ".join(f"{v:.2f}" for v in vals)
                     + f" | {sum(vals) / len(vals):.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--out", default="runs/ablations")
    p.add_argument("--only", action="append", help="run only these variants (repeatable)")
    p.add_argument("--evaluate-only", action="store_true",
                   help="re-evaluate the variants already trained in OUT with the current code "
                        "(the shield and heuristics evolve; compare all rows under one build)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_file = out / "ablations.json"
    rows = json.loads(results_file.read_text()) if results_file.is_file() else []
    for name in args.only or list(VARIANTS):
        if name not in VARIANTS:
            p.error(f"unknown variant {name!r}")
        if args.evaluate_only:
            old = next((r for r in rows if r["variant"] == name), None)
            if old is None or not (variant_dir(out, name) / "model.onnx").is_file():
                continue
            row = {**old, **evaluate_row(variant_dir(out, name) / "model.onnx", args.eval_episodes)}
        else:
            row = run_variant(name, args.episodes, args.eval_episodes, out)
        # Re-read before merging: several ablation processes may share one OUT directory.
        rows = json.loads(results_file.read_text()) if results_file.is_file() else []
        rows = [r for r in rows if r["variant"] != name] + [row]
        results_file.write_text(json.dumps(rows, indent=2) + "\n")
        print(json.dumps(row), flush=True)
    from ..evaluation import run_eval
    from ..sim.evaluate import eval_seeds

    recs = run_eval(BuildingConfig(), ["nearest", "etd"], list(PATTERNS), eval_seeds(0, args.eval_episodes), [False])
    heur = {h: {r["traffic"]: r["avg_wait_s"] for r in recs if r["policy"] == h} for h in ("nearest", "etd")}
    text = table(rows, heur)
    (out / "ablations.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
