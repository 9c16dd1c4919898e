#!/usr/bin/env python
"""Choose (on a tuning run) or apply (on a test run) the pass rule of the tracking check.

Reads the JSON lines of ``scripts/bench_tracking.py`` (each window tracked clean and with the
corruptions float +3 cm, teleport 10 cm, slide 0.15 m/s, speed 1.5x) and judges every tracked
motion with a rule: pass = no fall, and each statistic of the tracking summary within its limit
(``inf``: not used):

| criterion | summary statistic | flags |
| --- | --- | --- |
| joint error | ``mean_joint_error_m`` | the body does not follow |
| residual | the residual root force (median / mean / p90 over frames), m g | a force no contact gives |
| sink | ``-(mean_support_height_error_m)``: how far the simulated support foot stands below the reference's, m (``sink: contact``: over the frames the simulated support foot touches the environment) | a hovering reference (the body stands on the floor) |
| slip | how fast the reference's support foot moves away from the simulated one, median, m/s (``slip``: ``frame`` frame to frame, ``contact`` ... while the simulated foot touches, ``window`` over 0.3 s while it touches) | a sliding reference |
| root | ``max_root_error_m``: the largest root position error, m | a jump the body cannot make |
| jump | ``max_root_error_jump_m``: the largest frame-to-frame change of the root error vector, m | a one-frame jump (teleport) |
| drift | the simulated contacts' sustained slip: ``median_contact_drift_1s_m_per_s`` (``drift: 1s``), ``max_contact_drift_1s_m_per_s`` (``max1s``) or ``median_contact_drift_03s_m_per_s`` (``03s``), m/s | a body dragged along a sliding reference |
| peak | the largest mean residual over 0.3 s (``peak: 03s``) or 1 s (``1s``), m g | a short stretch that needs a force |
| sole | ``median_planted_sole_slip_m_per_s``: the reference's sole points' speed over the simulated planted ones, median, m/s | a stance foot that glides |
| glide | ``stance_glide_m_per_s`` minus the rule's ``glide_allowance_m`` (default 0) over ``stance_seconds``: how fast the reference's planted soles glide in one direction over the simulated planted ones (the stances' gap changes summed as vectors) beyond the allowance, m/s (``-inf`` without a stance) | a stance foot that glides |
| gap | ``stance_gap_rate_m_per_s`` minus the rule's ``gap_allowance_m`` (default 0) over ``stance_seconds``: how fast the reference's planted soles move away from the simulated planted ones over the stances beyond the allowance, m/s (``-inf``, passing, without a stance) | a stance foot that glides |

``--search``: exhaustive search over the limits (candidates: midpoints between the pooled sorted
values of each statistic, and ``inf``) for the rule that passes at least ``--min-clean-pass`` of
the clean windows and flags the largest mean share of the corrupted ones (each corruption
weighted alike); ties: fewer criteria, then the larger margin to the clean windows. ``--margin
M``: a limit must be at least ``M`` times the clean value it has to pass (a safety factor for
unseen clean motion; candidates then start at ``M`` times that value). ``--seeds``: the
runs given are the same windows tracked with different MPC sampling seeds (one file per seed);
each motion is then judged as ``CheckConfig.tracking_seeds`` does, every criterion on its median
run (:func:`lemo_phys.physics.checks.tracking_rule.median_criteria`), and ``--seeds-per-verdict N``
judges every window of the runs ``k .. k + N - 1`` (``k`` = each first file in turn) so the
table shows how the N-run verdict itself moves. ``--rule
JSON`` applies a given rule (e.g. the one chosen on the tuning set, to the test set) and prints the
table per motion, the limits as ``CheckConfig`` fields.

    .venv/bin/python scripts/tracking_rule_search.py /tmp/h3b/tune.jsonl --search
    .venv/bin/python scripts/tracking_rule_search.py /tmp/h3b/test.jsonl --rule '{"max_err": 0.12, ...}'
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from pathlib import Path

import numpy as np

ROWS = ("clean", "float +3 cm", "teleport 10 cm", "slide 0.15 m/s", "speed 1.5x")
RESIDUAL = {"median": "median_residual_force_m_g", "mean": "mean_residual_force_m_g", "p90": "p90_residual_force_m_g"}


def statistics(s: dict, residual: str, sink: str = "all", slip: str = "frame", drift: str = "1s", peak: str = "03s",
               gap_allowance_m: float = 0.0, glide_allowance_m: float = 0.0) -> dict[str, float]:  # fmt: skip
    """The rule's statistics of one tracking summary (NaN where missing; the stance gap ``-inf``,
    i.e. passing any limit, without a stance)."""
    stance_s = float(s.get("stance_seconds") or 0.0)
    def g(k: str, sign: float = 1.0) -> float:
        v = s.get(k)
        return float("nan") if v is None else sign * float(v)

    sink_key = "mean_support_height_error_m" if sink == "all" else "mean_support_height_error_in_contact_m"
    return {"err": g("mean_joint_error_m"), "res": g(RESIDUAL[residual]), "sink": g(sink_key, -1.0),
            "slip": g(SLIPS[slip]),
            "root": g("max_root_error_m"), "jump": g("max_root_error_jump_m"), "drift": g(DRIFTS[drift]),
            "peak": g(PEAKS[peak]), "sole": g("median_planted_sole_slip_m_per_s"),
            "gap": g("stance_gap_rate_m_per_s") - gap_allowance_m / stance_s if stance_s > 0 and s.get("stance_gap_rate_m_per_s") is not None
            else -math.inf,
            "glide": g("stance_glide_m_per_s") - glide_allowance_m / stance_s if stance_s > 0 and s.get("stance_glide_m_per_s") is not None
            else -math.inf}  # fmt: skip


CRITERIA = ("err", "res", "sink", "slip", "root", "jump", "drift", "peak", "sole", "gap", "glide")
#: the contacts' sustained slip: median / max over 1 s windows, median over 0.3 s windows
DRIFTS = {"1s": "median_contact_drift_1s_m_per_s", "max1s": "max_contact_drift_1s_m_per_s", "03s": "median_contact_drift_03s_m_per_s"}
#: the residual's peak: the largest mean over 0.3 s or 1 s
PEAKS = {"03s": "max_residual_force_03s_m_g", "1s": "max_residual_force_1s_m_g"}
#: the sink over all frames, or over the frames whose simulated support foot touches the environment
SINKS = ("all", "contact")
#: the slip: frame to frame (any support frames), frame to frame in contact, over 0.3 s in contact
SLIPS = {"frame": "median_support_slip_m_per_s", "contact": "median_support_slip_in_contact_m_per_s", "window": "median_support_slip_03s_m_per_s"}


def _stats(s: dict, rule: dict) -> dict[str, float]:
    return statistics(s, rule.get("residual", "median"), rule.get("sink", "all"), rule.get("slip", "frame"), rule.get("drift", "1s"),
                      rule.get("peak", "03s"), rule.get("gap_allowance_m", 0.0), rule.get("glide_allowance_m", 0.0))


def passes(s: dict, rule: dict) -> bool:
    """The rule's verdict on one summary: no fall and every statistic within its limit (NaN fails)."""
    if s["fell"]:
        return False
    st = _stats(s, rule)
    return all(st[c] <= rule.get(f"max_{c}", math.inf) for c in CRITERIA if math.isfinite(rule.get(f"max_{c}", math.inf)))


def passes_median(ss: list[dict], rule: dict) -> bool:
    """The rule's verdict on several runs of one motion: each criterion (the fall too) on its
    median run (ranked by the excess over the limit; rank ``(n - 1) // 2``), as
    :func:`lemo_phys.physics.checks.tracking_rule.median_criteria` does; with one run, :func:`passes`."""
    k = (len(ss) - 1) // 2
    if sorted(float(s["fell"]) for s in ss)[k] > 0:
        return False
    st = [_stats(s, rule) for s in ss]
    for c in CRITERIA:
        lim = rule.get(f"max_{c}", math.inf)
        if not math.isfinite(lim):
            continue
        ex = sorted(x[c] - lim if not math.isnan(x[c]) else math.inf for x, s in zip(st, ss) if x[c] > -math.inf)
        if ex and ex[(len(ex) - 1) // 2] > 0:
            return False
    return True


def seed_table(runs: list[list[dict]], rule: dict, n: int) -> None:
    """Per motion: the share of windows passed by the median-of-``n``-runs verdict, for each group
    of ``n`` consecutive seed files (cyclic), and per window the verdict of each group."""
    by = [{r["window"]: r for r in rs} for rs in runs]
    wins = sorted(set.intersection(*[set(b) for b in by]))
    groups = [[(g + j) % len(by) for j in range(n)] for g in range(len(by))] if n < len(by) else [list(range(len(by)))]
    print(f"\nmedian-of-{n}-runs verdicts over {len(by)} seed runs, groups {groups} (P pass, x flagged)\n")
    print("| motion | windows | " + " | ".join(f"passed, seeds {g}" for g in groups) + " |")
    print("|---|---|" + "---|" * len(groups))
    for row in ROWS:
        ws = [w for w in wins if all(row in b[w]["results"] for b in by)]
        if not ws:
            continue
        shares = [np.mean([passes_median([by[i][w]["results"][row] for i in g], rule) for w in ws]) for g in groups]
        print(f"| {row} | {len(ws)} | " + " | ".join(f"{100 * x:.0f} %" for x in shares) + " |")
    for row in ROWS:
        for w in wins:
            if all(row in b[w]["results"] for b in by):
                v = "".join("P" if passes_median([by[i][w]["results"][row] for i in g], rule) else "x" for g in groups)
                single = "".join("P" if passes(b[w]["results"][row], rule) else "x" for b in by)
                print(f"  {row:16s} {w:34s} median-of-{n}: {v}   single runs: {single}")


def read(paths: list[Path]) -> list[dict]:
    recs: dict[str, dict] = {}
    for p in paths:
        for line in p.read_text().splitlines():
            r = json.loads(line)
            if "results" in r:  # runs of the same windows with other motions merge
                if r["window"] in recs:
                    recs[r["window"]]["results"].update(r["results"])
                else:
                    recs[r["window"]] = r
    return list(recs.values())


def table(recs: list[dict], rule: dict) -> None:
    print("| motion | windows | fell % | mean joint error (cm) | residual (m g, " + rule.get("residual", "median")
          + ") | sink (cm) | slip (m/s) | max root error (cm) | root jump (cm) | contact drift (m/s) | residual peak (m g) | planted-sole slip (m/s) | stance gap beyond the allowance (m/s) | stance glide beyond the allowance (m/s) | pass % | s per 100 frames |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in ROWS:
        ss = [r["results"][row] for r in recs if row in r["results"]]
        if not ss:
            continue
        st = [_stats(s, rule) for s in ss]
        med = {c: float(np.nanmedian([x[c] if x[c] > -math.inf else np.nan for x in st])) for c in CRITERIA}
        fell = 100.0 * np.mean([s["fell"] for s in ss])
        ok = 100.0 * np.mean([passes(s, rule) for s in ss])
        spd = float(np.median([s["seconds_per_100_frames"] for s in ss]))
        print(f"| {row} | {len(ss)} | {fell:.0f} | {100 * med['err']:.1f} | {med['res']:.3f} | {100 * med['sink']:.1f} | {med['slip']:.3f} | "
              f"{100 * med['root']:.1f} | {100 * med['jump']:.1f} | {med['drift']:.3f} | {med['peak']:.3f} | {med['sole']:.3f} | {med['gap']:.3f} | {med['glide']:.3f} | {ok:.0f} | {spd:.1f} |")


def per_window(recs: list[dict], rule: dict) -> None:
    print("\nper window: mean joint error cm / residual m g / sink cm / root jump cm / contact drift m/s / residual peak m g / planted-sole slip m/s / stance gap beyond the allowance m/s / stance glide beyond the allowance m/s (-: no stance) (F: fell, x: flagged)\n")
    print("| window | " + " | ".join(ROWS) + " |")
    print("|---" * (len(ROWS) + 1) + "|")
    for r in recs:
        cells = []
        for row in ROWS:
            s = r["results"].get(row)
            if s is None:
                cells.append("")
                continue
            st = _stats(s, rule)
            gap = "-" if st["gap"] == -math.inf else f"{st['gap']:.3f}"
            gap += " / " + ("-" if st["glide"] == -math.inf else f"{st['glide']:.3f}")
            mark = "F " if s["fell"] else ""
            cells.append(f"{mark}{100 * st['err']:.1f} / {st['res']:.3f} / {100 * st['sink']:.1f} / {100 * st['jump']:.1f} / {st['drift']:.3f} / {st['peak']:.3f} / {st['sole']:.3f} / {gap}"
                         + ("" if passes(s, rule) else " x"))
        print(f"| {r['window']} | " + " | ".join(cells) + " |")


def search(recs: list[dict], min_clean: float, use: tuple[str, ...], max_cand: int = 6, margin_factor: float = 1.0,
           fixed: dict | None = None, gap_allowance_m: float = 0.0) -> dict:
    best: tuple | None = None
    variants = itertools.product(RESIDUAL if "res" in use else ("median",), SINKS if "sink" in use else ("all",),
                                 SLIPS if "slip" in use else ("frame",), DRIFTS if "drift" in use else ("1s",),
                                 PEAKS if "peak" in use else ("03s",))  # fmt: skip
    if fixed:  # variants given (e.g. {"residual": "mean"}): only those
        variants = [v for v in variants if all(dict(zip(("residual", "sink", "slip", "drift", "peak"), v)).get(k, x) == x for k, x in fixed.items())]
    for residual, sink, slip, drift, peak in variants:
        st = {row: [statistics(r["results"][row], residual, sink, slip, drift, peak, gap_allowance_m) for r in recs if row in r["results"]]
              for row in ROWS}  # fmt: skip
        fell = {row: np.array([r["results"][row]["fell"] for r in recs if row in r["results"]]) for row in ROWS}
        vals = {row: {c: np.array([x[c] for x in st[row]]) for c in CRITERIA} for row in ROWS}
        cand = {}
        for c in CRITERIA:
            if c not in use:
                cand[c] = [math.inf]
                continue
            pooled = np.unique(np.concatenate([vals[row][c][np.isfinite(vals[row][c])] for row in ROWS]))
            mids = (pooled[1:] + pooled[:-1]) / 2.0 if len(pooled) > 1 else np.zeros(0)
            # limits below the k-th largest clean value fail more clean windows than allowed
            cv = np.sort(np.nan_to_num(vals["clean"][c], nan=np.inf))[::-1]
            k = int(math.floor((1.0 - min_clean) * len(cv) + 1e-9))
            floor = cv[min(k, len(cv) - 1)] if len(cv) else -math.inf
            if margin_factor > 1.0 and math.isfinite(floor):
                lo = floor * margin_factor if floor > 0 else floor / margin_factor
                above = mids[mids >= lo]
                cand[c] = [lo] + list(above[:max_cand - 1]) + [math.inf]
            else:
                cand[c] = list(mids[mids > floor][:max_cand]) + [math.inf]
        # per criterion and candidate: (row -> bool array within)
        within = {c: {row: np.stack([np.nan_to_num(vals[row][c], nan=np.inf) <= t for t in cand[c]]) for row in ROWS} for c in CRITERIA}
        for idx in itertools.product(*[range(len(cand[c])) for c in CRITERIA]):
            ok = {row: ~fell[row] for row in ROWS}
            for c, i in zip(CRITERIA, idx):
                for row in ROWS:
                    ok[row] = ok[row] & within[c][row][i]
            clean = float(ok["clean"].mean())
            if clean < min_clean:
                continue
            flag = float(np.mean([1.0 - ok[row].mean() for row in ROWS[1:]]))
            n_used = sum(1 for c, i in zip(CRITERIA, idx) if math.isfinite(cand[c][i]))
            # margin: the smallest relative gap between a used limit and the largest clean value it passes
            margin = min((cand[c][i] / max(np.nanmax(np.where(ok["clean"], vals["clean"][c], np.nan)), 1e-9) if ok["clean"].any() else 1.0)
                         for c, i in zip(CRITERIA, idx) if math.isfinite(cand[c][i])) if n_used else math.inf
            key = (flag, -n_used, margin)
            if best is None or key > best[0]:
                best = (key, {"residual": residual, "sink": sink, "slip": slip, "drift": drift, "peak": peak, "gap_allowance_m": gap_allowance_m, **{f"max_{c}": cand[c][i] for c, i in zip(CRITERIA, idx)}}, clean)
    if best is None:
        raise SystemExit("no rule passes that share of the clean windows")
    (flag, _, margin), rule, clean = best
    print(f"best rule: clean pass {100 * clean:.0f} %, mean flagged share of the corruptions {100 * flag:.0f} %, margin x{margin:.2f}")
    return rule


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="JSON lines of scripts/bench_tracking.py")
    ap.add_argument("--search", action="store_true", help="choose the rule on these runs (tuning set)")
    ap.add_argument("--min-clean-pass", type=float, default=0.9, help="share of clean windows the rule must pass")
    ap.add_argument("--use", default="err,res,sink,slip,root", help="criteria the search may use, comma-separated (of " + ",".join(CRITERIA) + ")")
    ap.add_argument("--margin", type=float, default=1.0, help="a limit is at least this factor times the clean value it passes")
    ap.add_argument("--max-cand", type=int, default=6, help="candidate limits per criterion")
    ap.add_argument("--variants", default="{}", help='fix statistic variants for the search (JSON, e.g. {"residual": "mean", "drift": "1s"})')
    ap.add_argument("--exclude", default="", help="leave out windows whose name contains one of these (comma-separated), e.g. cmu09/ (runs)")
    ap.add_argument("--seeds", action="store_true", help="the runs are one file per MPC seed: judge median-of-N-runs verdicts")
    ap.add_argument("--seeds-per-verdict", type=int, default=0, help="with --seeds: runs per verdict (0: all files)")
    ap.add_argument("--gap-allowance", type=float, default=0.0, help="the search's stance-gap allowance, m (rule field gap_allowance_m)")
    ap.add_argument("--rule", default=None, help="apply this rule (JSON: residual, sink, slip, drift, peak, max_err, max_res, max_sink, max_slip, max_root, max_jump, max_drift, max_peak, max_gap, gap_allowance_m)")
    args = ap.parse_args()
    drop = [x for x in args.exclude.split(",") if x]
    if args.seeds:
        rule = {k: (math.inf if v is None else v) for k, v in json.loads(args.rule or "{}").items()}
        runs = [[r for r in read([p]) if not any(x in r["window"] for x in drop)] for p in args.runs]
        print("rule: " + json.dumps({k: (None if isinstance(v, float) and math.isinf(v) else v) for k, v in rule.items()}))
        seed_table(runs, rule, args.seeds_per_verdict or len(runs))
        return
    recs = read(args.runs)
    recs = [r for r in recs if not any(x in r["window"] for x in drop)]
    if args.search:
        rule = search(recs, args.min_clean_pass, tuple(args.use.split(",")), args.max_cand, args.margin, json.loads(args.variants), args.gap_allowance)
    else:
        rule = {k: (math.inf if v is None else v) for k, v in json.loads(args.rule or "{}").items()}  # null (as --search prints inf): not used
    print("rule: " + json.dumps({k: (None if isinstance(v, float) and math.isinf(v) else (round(v, 4) if isinstance(v, float) else v))
                                 for k, v in rule.items()}) + "\n")  # fmt: skip
    table(recs, rule)
    per_window(recs, rule)


if __name__ == "__main__":
    main()
