"""`liftshield train | export | report | results`. torch is imported inside the commands only,
so a runtime-only install (no torch) gets one clear line and exit 2 instead of a traceback."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import UsageError
from .config import PRESETS, TRAFFIC, make_train_config, parse_sets


def register(sub) -> None:
    p = sub.add_parser("train", help="train the multi-agent DQN dispatch policy")
    p.add_argument("--preset", default="best", help=f"{' or '.join(PRESETS)} (default best)")
    p.add_argument("--episodes", type=int)
    p.add_argument("--traffic", help=f"one of {', '.join(TRAFFIC)} (default mix: the four in turn)")
    p.add_argument("--n-floors", type=int)
    p.add_argument("--n-elevators", type=int)
    p.add_argument("--config", help="building config TOML")
    p.add_argument("--seed", type=int, help="training seed (episodes use seeds >= 1,000,000)")
    p.add_argument("--out", default="runs/default", help="run directory (checkpoint.pt, log.jsonl)")
    p.add_argument("--resume", help="continue the run in this directory")
    p.add_argument("--arrivals", metavar="LOG.csv",
                   help="replay this arrival log (time_s,origin,destination) as every training "
                        "episode's passengers, e.g. one `controller --record-arrivals` wrote")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a TrainConfig field (ablations), e.g. --set double_dqn=false")
    p.set_defaults(run=run_train)

    p = sub.add_parser("export", help="export a checkpoint to ONNX with a manifest beside it")
    p.add_argument("checkpoint")
    p.add_argument("--out", required=True, help="model.onnx path")
    p.add_argument("--weights", default="best", choices=("best", "final"),
                   help="best-on-validation (default) or final weights")
    p.add_argument("--eval-episodes", type=int, default=20,
                   help="evaluation seeds per pattern recorded in the manifest (0 = none)")
    p.set_defaults(run=run_export)

    p = sub.add_parser("report", help="PNG plots and a markdown summary of a training run")
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=20, help="evaluation seeds per pattern")
    p.set_defaults(run=run_report)

    p = sub.add_parser("results", help="write the results page of a shipped model")
    p.add_argument("--model", default="models/default.onnx")
    p.add_argument("--out", default="docs/results.md")
    p.add_argument("--episodes", type=int, default=50)
    p.set_defaults(run=run_results)


def need_torch() -> None:
    try:
        import torch  # noqa: F401
        import onnx  # noqa: F401
    except ImportError as err:
        raise UsageError(f"this command needs the training extras ({err.name} is not installed): "
                         "pip install 'liftshield[train]'") from None


def run_train(args) -> int:
    if args.traffic is not None and args.traffic not in TRAFFIC:
        raise UsageError(f"--traffic: unknown pattern {args.traffic!r} (known: {', '.join(TRAFFIC)})")
    overrides = parse_sets(args.set)  # bad flags are refused before torch is even imported
    need_torch()
    from ..evaluation import building_config
    from .checkpoint import check_shape, load, restore, save
    from .config import preset
    from .dqn import Progress, Trainer

    if args.resume:
        if args.arrivals:
            raise UsageError("--arrivals with --resume: the run keeps the log it started with")
        out = Path(args.resume)
        path = out / "checkpoint.pt"
        data = load(path)
        if args.n_floors is not None or args.n_elevators is not None or args.config:
            check_shape(data, building_config(args), path)
        cfg = data["train_config"]
        if args.episodes is not None:
            cfg = make_train_config({"episodes": args.episodes}, cfg)
        trainer = restore(data, path, cfg)
        truncate_log(out / "log.jsonl", trainer.episode)
        print(f"resuming {path} at episode {trainer.episode}/{cfg.episodes}", file=sys.stderr)
    else:
        if args.arrivals:  # recorded with its digest: the manifest names the traffic it learnt
            import hashlib

            from ..sim.traffic import load_arrival_log

            building = building_config(args)
            load_arrival_log(args.arrivals, building)  # a bad log: one line, before torch works
            overrides["arrivals"] = str(Path(args.arrivals).resolve())
            overrides["arrivals_sha256"] = hashlib.sha256(Path(args.arrivals).read_bytes()).hexdigest()
        cfg = preset(args.preset, episodes=args.episodes, traffic=args.traffic, seed=args.seed,
                     **overrides)
        out = Path(args.out)
        trainer = Trainer(cfg, building_config(args))
        log = out / "log.jsonl"
        if log.is_file():  # a fresh run replaces an old run's log (use --resume to continue it)
            print(f"starting afresh in {out}: replacing its log.jsonl", file=sys.stderr)
            log.unlink()
    summary = trainer.train(out, Progress(cfg.episodes), save=lambda t: save(t, out / "checkpoint.pt"))
    print(f"trained {summary['episodes']} episodes ({summary['env_steps']} steps, "
          f"{summary['updates']} updates) in {summary['wall_s']:.1f} s wall, "
          f"{summary['steps_per_s']:.0f} steps/s; best validation wait {summary['best_validation_wait_s']:.2f} s; "
          f"checkpoint {out / 'checkpoint.pt'}")
    return 0


def truncate_log(log: Path, episode: int) -> None:
    """Drop the log records written after the checkpoint (a run killed between checkpoints), so
    the resumed run's records follow on without duplicates."""
    if not log.is_file():
        return
    import json

    keep = []
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("phase") == "train" and rec["episode"] >= episode:
            break
        if rec.get("phase") != "done":
            keep.append(line)
    log.write_text("".join(k + "\n" for k in keep))


def run_export(args) -> int:
    need_torch()
    import json

    from ..sim.config import make_config
    from .export import export, write_manifest
    from .results import manifest_evaluation

    meta = export(args.checkpoint, args.out, args.weights)
    building = make_config(json.loads(meta["building"]))  # evaluate on the model's own building
    evaluation = manifest_evaluation(args.out, args.eval_episodes, building) if args.eval_episodes > 0 else []
    training = _training_summary(Path(args.checkpoint).parent)
    manifest = write_manifest(args.out, meta, evaluation,
                              f"liftshield export {args.checkpoint} --out {args.out}", training)
    print(f"wrote {args.out} and {manifest}")
    return 0


def _training_summary(run_dir: Path) -> dict:
    import json

    log = run_dir / "log.jsonl"
    if not log.is_file():
        return {}
    done = [json.loads(line) for line in log.read_text().splitlines() if '"phase": "done"' in line]
    return done[-1] if done else {}


def run_report(args) -> int:
    need_torch()
    from .report import report

    for path in report(Path(args.run_dir), args.episodes):
        print(f"wrote {path}")
    return 0


def run_results(args) -> int:
    from .results import write_results

    if args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    write_results(args.model, args.out, args.episodes)
    print(f"wrote {args.out}")
    return 0
