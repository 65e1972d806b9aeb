"""`liftshield report RUN_DIR`: the learning curve and the policy-vs-heuristics chart as PNGs, and
a markdown summary, from the run's JSONL log and an evaluation of its checkpoint (exported to
RUN_DIR/model.onnx and run through the same ONNX runner as the controller)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..evaluation import format_table
from ..sim.config import PATTERNS, make_config
from .export import export
from .results import HEURISTICS, evaluate_model


def read_log(run_dir: Path) -> list[dict]:
    log = run_dir / "log.jsonl"
    if not log.is_file():
        raise UsageError(f"{run_dir}: no log.jsonl there (not a training run directory)")
    try:
        return [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    except json.JSONDecodeError as err:
        raise UsageError(f"{log}: malformed line ({err.msg})") from None


def smooth(values: list[float], k: int = 20) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if len(v) < k:
        return v
    return np.convolve(v, np.ones(k) / k, mode="valid")


def plot_learning(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    train = [r for r in records if r["phase"] == "train"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for pattern in PATTERNS:
        eps = [r for r in train if r["traffic"] == pattern]
        if eps:
            ys = smooth([r["avg_wait_s"] for r in eps], 10)
            ax1.plot([r["episode"] for r in eps][len(eps) - len(ys):], ys, label=pattern)
    ax1.set(xlabel="episode", ylabel="average wait s (training episodes, smoothed)", yscale="log",
            title="learning curve")
    ax1.legend()
    vals = [r for r in records if r["phase"] == "validate"]
    base = [r for r in records if r["phase"] == "baseline"]
    if vals:
        ax2.plot([r["episode"] for r in vals], [r["score"] for r in vals], "o-", label="policy (greedy)")
    for b in base:
        ax2.axhline(b["score"], color="grey", ls="--", label=f"{b['policy']} (same seeds)")
    ax2.set(xlabel="episode", ylabel="mean avg wait s over patterns", title="validation (training-range seeds)")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_waits(records: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted({(r["policy"], r["shield"]) for r in records},
                  key=lambda p: (p[0] != "model", p[0] in HEURISTICS and HEURISTICS.index(p[0]), p[1]))
    fig, ax = plt.subplots(figsize=(11, 4.5))
    width = 0.8 / len(rows)
    x = np.arange(len(PATTERNS))
    for j, (policy, shield) in enumerate(rows):
        by = {r["traffic"]: r for r in records if (r["policy"], r["shield"]) == (policy, shield)}
        ys = [by[p]["avg_wait_s"] for p in PATTERNS]
        err = [by[p]["avg_wait_ci95_s"] for p in PATTERNS]
        label = policy if policy != "model" else f"policy, shield {shield}"
        ax.bar(x + j * width - 0.4 + width / 2, ys, width, yerr=err, label=label)
    ax.set_xticks(x, PATTERNS)
    ax.set(ylabel="average wait s (95% CI)", title="policy against the heuristics (evaluation seeds)")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def report(run_dir: Path, episodes: int) -> list[Path]:
    records = read_log(run_dir)
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    model = run_dir / "model.onnx"
    meta = export(run_dir / "checkpoint.pt", model)
    evaluation = evaluate_model(model, episodes, config=make_config(json.loads(meta["building"])))
    curve, waits, md = run_dir / "learning_curve.png", run_dir / "waits.png", run_dir / "report.md"
    plot_learning(records, curve)
    plot_waits(evaluation, waits)
    done = [r for r in records if r["phase"] == "done"]
    pre = [r for r in records if r["phase"] == "pretrain"]
    vals = [r for r in records if r["phase"] == "validate"]
    base = [r for r in records if r["phase"] == "baseline"]
    lines = [f"# Training run `{run_dir}`", ""]
    if done:
        d = done[-1]
        lines += [f"{d['episodes']} episodes, {d['env_steps']} steps, {d['updates']} gradient steps in "
                  f"{d['wall_s']:.0f} s wall ({d['steps_per_s']:.0f} steps/s).", ""]
    if pre:
        lines += [f"Imitation warm start: {pre[-1]['demo_transitions']} ETD transitions, "
                  f"{pre[-1]['updates']} pretraining steps ({pre[-1]['wall_s']:.0f} s).", ""]
    if vals:
        best = min(vals, key=lambda r: r["score"])
        lines += [f"Validation (training-range seeds, mean avg wait over the patterns): first "
                  f"{vals[0]['score']:.2f} s, best {best['score']:.2f} s at {best['at']}, last {vals[-1]['score']:.2f} s"
                  + (f"; {base[0]['policy']} on the same seeds {base[0]['score']:.2f} s." if base else "."), ""]
    lines += ["![learning curve](learning_curve.png)", "", "![average wait](waits.png)", "",
              f"## Evaluation ({episodes} seeds per pattern, the checkpoint's exported weights)", ""]
    for pattern in PATTERNS:
        lines += ["```", format_table(evaluation, pattern), "```", ""]
    md.write_text("\n".join(lines))
    return [curve, waits, md]
