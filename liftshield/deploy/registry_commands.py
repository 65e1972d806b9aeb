"""`liftshield registry add|list|show|path|alias` and `liftshield promote` (docs/deployment.md).

Exit codes: 0 done (promoted), 1 the gate refused, 2 a usage error (one line, no traceback)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from datetime import datetime, timezone

from ..errors import UsageError
from .registry import ENV, GATED, Registry, check_alias, check_building, default_root, now, parse_version, user

MAX_REASON = 500


def register(sub) -> None:
    reg = sub.add_parser("registry", help="the model registry: versions, manifests, evidence, aliases")
    verbs = reg.add_subparsers(dest="verb", required=True, parser_class=type(reg))
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--registry", help=f"registry directory (default ${ENV} or ./registry)")

    p = verbs.add_parser("add", parents=[common], help="register an ONNX policy (copied in, named by its sha256)")
    p.add_argument("model", help="MODEL.onnx (its NAME.manifest.json beside it is checked and kept)")
    p.add_argument("--name", help="a label for the policy (default: the file's stem)")
    p.add_argument("--manifest", help="the export manifest, when not beside the model")
    p.add_argument("--checkpoint", help="the checkpoint it was exported from (for the gate's parity check)")
    p.set_defaults(run=run_add)

    p = verbs.add_parser("list", parents=[common], help="every version with its aliases and last gate verdict")
    p.add_argument("--json", action="store_true", help="print the index as JSON")
    p.set_defaults(run=run_list)

    p = verbs.add_parser("show", parents=[common], help="one version: manifest, aliases, evidence")
    p.add_argument("version", help="a version number (3 or v3) or an alias (champion, challenger)")
    p.add_argument("--building", help="resolve an alias for this building")
    p.add_argument("--json", action="store_true", help="print the version's manifest as JSON")
    p.set_defaults(run=run_show)

    p = verbs.add_parser("path", parents=[common], help="the version's ONNX file (sha256 verified), for --policy")
    p.add_argument("version", help="a version number or an alias")
    p.add_argument("--building", help="resolve an alias for this building")
    p.set_defaults(run=run_path)

    p = verbs.add_parser("alias", parents=[common], help=f"point an alias (e.g. challenger) at a version; {GATED} only via promote")
    p.add_argument("alias")
    p.add_argument("version")
    p.add_argument("--building", help="for this building only (overrides the site's alias)")
    p.set_defaults(run=run_alias)

    p = sub.add_parser("promote", parents=[common], help="make a version champion if it passes the gate (evidence kept)")
    p.add_argument("version")
    p.add_argument("--building", help="champion for this building only (default: the site)")
    p.add_argument("--budget", default="full", help="full (default) or smoke (tests, dry runs)")
    p.add_argument("--suite-profile", help="hypothesis profile of the safety suite: thorough or ci")
    p.add_argument("--falsify-episodes", type=int, help="the falsifier's episode budget")
    p.add_argument("--falsify-seconds", type=float, help="the falsifier's time budget")
    p.add_argument("--eval-seeds", type=int, help="paired-evaluation episodes per pattern")
    p.add_argument("--eval-seed", type=int, help="first paired-evaluation seed (default 500000)")
    p.add_argument("--margin-pct", type=float, help="allowed regression, %% of the baseline's wait (default 5)")
    p.add_argument("--latency-p99-ms", type=float, help="decision-latency budget, p99 ms (default 20)")
    p.add_argument("--fail-fast", action="store_true", help="stop at the first failed check (the rest: not run)")
    p.add_argument("--override", action="store_true", help="promote even if the gate refuses (needs --reason)")
    p.add_argument("--reason", help="why the override (recorded in the evidence and the audit log)")
    p.set_defaults(run=run_promote)


def _registry(args) -> Registry:
    return Registry(default_root(args.registry))


def lookup(reg: Registry, text: str, building: str | None = None) -> int:
    """A version number, or an alias resolved for the building (else the site)."""
    if text and text.lstrip("v").isdigit():
        v = parse_version(text)
        reg.entry(reg.require(), v)
        return v
    check_alias(text)
    v = reg.resolve(text, check_building(building))
    if v is None:
        where = f"building {building} or the site" if building else "the site"
        raise UsageError(f"unknown alias {text!r} for {where}")
    return v


def run_add(args) -> int:
    reg = _registry(args)
    version, created = reg.add(args.model, args.name, args.manifest, args.checkpoint)
    e = reg.entry(reg.load(), version)
    if created:
        print(f"added {args.model} as version {version} (sha256 {e['sha256'][:12]}, {e['shape']}, "
              f"observation v{e['obs_version']}) in {reg.root}")
    else:
        print(f"{args.model} is already version {version} (same sha256 {e['sha256'][:12]})")
    return 0


def run_list(args) -> int:
    reg = _registry(args)
    index = reg.require()
    if args.json:
        print(json.dumps(index, indent=2, sort_keys=True))
        return 0
    print(f"{'version':<8} {'name':<20} {'sha256':<12} {'shape':<6} {'obs':<4} {'gate':<9} aliases")
    for v, e in reg.versions():
        gate = (e.get("gate") or {}).get("verdict", "-")
        print(f"{'v' + str(v):<8} {e['name'][:20]:<20} {e['sha256'][:12]:<12} {e['shape']:<6} "
              f"v{e['obs_version']:<3} {gate:<9} {', '.join(reg.aliases_of(v, index)) or '-'}")
    return 0


def run_show(args) -> int:
    reg = _registry(args)
    v = lookup(reg, args.version, args.building)
    m = reg.manifest(v)
    if args.json:
        print(json.dumps(m, indent=2, sort_keys=True))
        return 0
    index = reg.require()
    e = reg.entry(index, v)
    run = m.get("training_run") or {}
    obs = m.get("observation") or {}
    b = m.get("building") or {}
    lines = [f"version {v}: {m['name']}",
             f"  sha256       {m['sha256']} ({m['bytes']} bytes) -> {reg.root / m['blob']}",
             f"  added        {m['added']} by {m['added_by']} from {m['source']}",
             f"  building     {b.get('n_floors')} floors x {b.get('n_elevators')} cars, capacity {b.get('capacity')}",
             f"  observation  v{obs.get('obs_version')}, {obs.get('obs_dim')} per car, {obs.get('n_actions')} actions",
             f"  training     config digest {m.get('train_config_digest')}, {run.get('episodes')} episodes, "
             f"{run.get('env_steps')} steps, {run.get('weights')} weights",
             f"  exported by  {run.get('export_command') or '(no export manifest)'}",
             f"  checkpoint   {run.get('checkpoint') or '(none registered)'}",
             f"  aliases      {', '.join(reg.aliases_of(v, index)) or '-'}"]
    gate = e.get("gate")
    lines.append(f"  last gate    {gate['verdict']} at {gate['time']} ({gate['evidence']})" if gate else
                 "  last gate    (never run)")
    evaluation = (m.get("export_manifest") or {}).get("evaluation") or []
    if evaluation:
        lines.append(f"  export evaluation ({len(evaluation)} rows, seeds from {evaluation[0].get('seed')}):")
        lines += [f"    {r['traffic']:<13} shield {r['shield']:<3} {r['avg_wait_s']:6.2f} ± "
                  f"{r['avg_wait_ci95_s']:.2f} s, max {r['max_wait_s']:.0f} s, violations {r['violations_total']}"
                  for r in evaluation]
    files = reg.evidence_files(v)
    lines.append(f"  evidence     {len(files)} file(s)" + "".join(f"\n    {f}" for f in files))
    print("\n".join(lines))
    return 0


def run_path(args) -> int:
    reg = _registry(args)
    print(reg.model_path(lookup(reg, args.version, args.building)).resolve())
    return 0


def run_alias(args) -> int:
    reg = _registry(args)
    v = lookup(reg, args.version)
    previous = reg.set_alias(args.alias, v, args.building)
    where = f"building {args.building}" if args.building else "the site"
    print(f"{args.alias} -> v{v} for {where}" + (f" (was v{previous})" if previous else ""))
    return 0


def run_promote(args) -> int:
    from . import gate

    if args.override and not (args.reason and args.reason.strip()):
        raise UsageError("--override needs --reason TEXT (recorded in the evidence and the audit log)")
    if args.reason and not args.override:
        raise UsageError("--reason goes with --override")
    reason = (args.reason or "").strip()
    if len(reason) > MAX_REASON or "\n" in reason:
        raise UsageError(f"--reason: one line of at most {MAX_REASON} characters")
    if args.budget not in gate.BUDGETS:
        raise UsageError(f"--budget: expected {' or '.join(gate.BUDGETS)}, got {args.budget!r}")
    budget = gate.with_overrides(
        gate.BUDGETS[args.budget], suite_profile=args.suite_profile, falsify_episodes=args.falsify_episodes,
        falsify_seconds=args.falsify_seconds, eval_seeds=args.eval_seeds, eval_seed=args.eval_seed,
        margin_pct=args.margin_pct, latency_p99_ms=args.latency_p99_ms)
    reg = _registry(args)
    building = check_building(args.building)
    version = lookup(reg, args.version, building)
    candidate = _candidate(reg, version, building)
    command = promote_command(args)
    scope = f"building {building}" if building else "the site"
    print(f"gate: version {version} for {scope}, budget {args.budget}; champion now "
          f"{'v' + str(candidate.champion) if candidate.champion else 'none'}", file=sys.stderr)

    def progress(ch):
        print(f"  {ch.name:<18} {ch.status:<11} {ch.figure} [{ch.seconds:.0f} s]", file=sys.stderr, flush=True)

    checks = gate.run_gate(candidate, budget, progress, args.fail_fast)
    passed = all(ch.ok for ch in checks)
    with reg.lock():
        index = reg.require()
        champion_now = reg.resolve(GATED, building, index)
        if champion_now != candidate.champion:  # someone promoted meanwhile: this gate judged the old one
            checks.append(gate.Check("champion-unchanged", "fail", f"the champion changed during the gate "
                                     f"(v{candidate.champion} -> v{champion_now}): run the gate again"))
            passed = False
        promoted = passed or args.override
        verdict = "pass" if passed else "override" if args.override else "refused"
        who, when = user(), now()
        override = {"user": who, "reason": reason, "needed": not passed} if args.override else None
        ev = gate.evidence(candidate, budget, checks, building, verdict, promoted, override, when, who, command)
        stem = datetime.now(timezone.utc).strftime("promote-%Y%m%dT%H%M%S%fZ")
        json_path, md_path = reg.record_gate(version, stem, ev, gate.markdown(ev))
        rel = str(json_path.relative_to(reg.root))
        reg.audit("promote", version=version, building=building, verdict=verdict, failed=ev["failed"],
                  override=bool(args.override), reason=reason or None, evidence=rel)
        if promoted:
            reg.assign(GATED, version, building, via="promote", verdict=verdict, evidence=rel)
    failed = [ch for ch in checks if ch.status in ("fail", "unavailable")]
    if promoted:
        note = f" (OVERRIDE: {len(failed)} check(s) failed: {', '.join(c.name for c in failed)})" if failed else ""
        print(f"promoted v{version} to {GATED} for {scope}{note}; evidence {md_path}")
        return 0
    print(f"refused v{version}: " + "; ".join(f"{c.name} {c.status}: {c.figure}" for c in failed)
          + f"; evidence {md_path}")
    return 1


def promote_command(args) -> str:
    """The command as an operator would retype it (for the evidence)."""
    words = ["liftshield", "promote", args.version]
    for flag in ("registry", "building", "budget", "suite_profile", "falsify_episodes", "falsify_seconds",
                 "eval_seeds", "eval_seed", "margin_pct", "latency_p99_ms", "reason"):
        value = getattr(args, flag)
        if value is not None and not (flag == "budget" and value == "full"):
            words += ["--" + flag.replace("_", "-"), str(value)]
    words += ["--" + f.replace("_", "-") for f in ("fail_fast", "override") if getattr(args, f)]
    return " ".join(shlex.quote(w) for w in words)


def _candidate(reg: Registry, version: int, building: str | None):
    from ..sim.config import make_config
    from .gate import Candidate

    m = reg.manifest(version)
    path = reg.model_path(version).resolve()  # verified against its sha256; absolute for the suite's cwd
    champion = reg.resolve(GATED, building)
    c = Candidate(version=version, path=path, sha256=m["sha256"], config=make_config(m["building"]), manifest=m,
                  champion=champion)
    if champion is not None:
        c.champion_path = reg.model_path(champion).resolve()
        c.champion_sha256 = reg.entry(reg.require(), champion)["sha256"]
        champ_shape = reg.manifest(champion)["building"]
        if (champ_shape["n_floors"], champ_shape["n_elevators"]) != (c.config.n_floors, c.config.n_elevators):
            raise UsageError(f"v{version} is for {c.config.n_floors}x{c.config.n_elevators}, the champion v{champion} "
                             f"for {champ_shape['n_floors']}x{champ_shape['n_elevators']}: promote it for its own "
                             "building (--building)")
    return c
