"""The physics-probe report (`dreamsac sweep probe --report`, `dreamsac report --probe`).

From the runs of an offline probe study (docs/results/probe/): the fitted world models (phase
"train", each with RUN/eval/metrics.json) and the offline adaptations (phase "adapt", each
with RUN/curve.jsonl). Writes OUT/report.md, OUT/report.html (images inlined), the figures
under OUT/figures/, and OUT/summary.json with every number and the targets' verdicts.

Tables, mean ± std over seeds (per row, the lowest value in bold, the references included, so a
reference that beats every model shows; the references are the same data for every run of a
task, so they have no spread):
    per probe   foreground MSE, position error, share of bodies lost, state read-out RMSE at
                each horizon, conditioned on C = 5 real frames and on 1, beside "copy" and
                "mean frame" (and, for positions, "mean position": the bodies held at their mean)
    one step    the learned prior's one-step KL against the "copy" prior, and the held-out R^2
                of the filtered latent and of h for positions and momenta
    energy      Pearson(H_phi, true energy) and sigma_H with Euler vs leapfrog
    long horizon  VPT (median and IQR over windows) beside "copy" and "mean frame", its cap and
                mean(truth^2), Pearson(H_phi, E), the drift of H_phi relative to its spread, and
                the polynomial read-out R^2 of positions and momenta
    adaptation  the curves' first and last points, and the updates each mode needs to reach
                DreamerV3's final fine-tuned foreground MSE
The study's targets (`check_targets`) are checked from the same numbers and printed as met /
not met.
"""

from __future__ import annotations

import html
import json
import math
import shutil
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from dreamsac.checkpoint import atomic_write_text
from dreamsac.evaluation.plots import bands_png
from dreamsac.evaluation.report import CSS, Cell, Run, Table, img_tag, label_order, load_runs, md_escape, safe_name


@dataclass
class DigitsCell(Cell):
    """A cell with its own number of digits (VPT in steps beside R^2 in one table)."""
    digits: int = 3

    def text(self, digits: int) -> str:
        return super().text(self.digits)


SCORES = (("foreground_mse", "fg MSE"), ("position_error", "position error"), ("position_lost", "bodies lost"),
          ("position_error_found", "position error, found bodies"))
REFS = (("copy", "copy (ref.)"), ("mean_frame", "mean frame (ref.)"), ("mean_position", "mean position (ref.)"))


def _fits(runs: list[Run]) -> list[Run]:
    return [r for r in runs if r.phase == "train" and r.eval and "prediction" in r.eval]


def _by(runs, *keys):
    out = defaultdict(list)
    for r in runs:
        out[tuple(getattr(r, k) for k in keys)].append(r)
    return out


def _by_task_label(runs):
    """[((task, label), runs)], by task and then in the methods' display order."""
    return sorted(_by(runs, "task", "label").items(), key=lambda kv: (kv[0][0], label_order(kv[0][1])))


def _horizons(runs: list[Run]) -> list[str]:
    hs = {h for r in runs for h in r.eval["prediction"]["foreground_mse"]}
    return sorted(hs, key=int)


def prediction_table(runs: list[Run], task: str, key: str) -> Table | None:
    """key: "prediction_context" (C real frames) or "prediction" (one frame)."""
    sel = [r for r in _fits(runs) if r.task == task and key in r.eval]
    if not sel:
        return None
    labels = sorted({r.label for r in sel}, key=label_order)
    hs = _horizons(sel)
    rows = []
    for score, name in SCORES:
        if not any(score in r.eval[key] for r in sel):
            continue
        for h in hs:
            cells = [Cell([r.eval[key][score][h] for r in sel if r.label == lab and score in r.eval[key]])
                     for lab in labels]
            refs = sel[0].eval[key]["references"]   # mean_position: position scores only, absent from older runs
            cells += [Cell([refs[ref][score][h]] if score in refs.get(ref, {}) else []) for ref, _ in REFS]
            rows.append(([name, h], cells))
    ro = [r for r in sel if "state_readout" in r.eval]
    if ro and key == "prediction":  # the read-out's rollout starts from one frame
        for h in hs:
            cells = [Cell([r.eval["state_readout"]["model"][h] for r in ro if r.label == lab]) for lab in labels]
            cells += [Cell([ro[0].eval["state_readout"]["copy"][h]]), Cell([ro[0].eval["state_readout"]["mean"][h]])]
            rows.append((["state RMSE", h], cells))
    ctx = sel[0].eval[key].get("context", 1)
    title = f"{task}: open-loop prediction from {ctx} real frame{'s' if ctx > 1 else ''} (lower is better)"
    note = ("fg MSE: squared error on the pixels where truth or prediction leave the background, per true "
            "foreground pixel; position error: world units, a lost body counts as the image width (of found bodies: "
            "the distance over the bodies found alone, blank where every body is lost); state "
            "RMSE: a ridge read-out from the latent to body positions and momenta, fit on half of the "
            "evaluation episodes, scored on the other half (its references: the first frame's read-out "
            "held still, and the mean target). Mean ± std over seeds; each score is the mean over the "
            "first H predicted steps.")
    return Table(title, ["score", "H"], labels + [n for _, n in REFS], rows, digits=3, note=note).bold_best(lower=True)


def one_step_table(runs: list[Run]) -> Table | None:
    sel = [r for r in _fits(runs) if "readout_r2" in r.eval.get("one_step", {})]
    if not sel:
        return None
    rows = []
    for (task, label), rs in _by_task_label(sel):
        one = [r.eval["one_step"] for r in rs]
        rows.append(([task, label], [Cell([o["kl"]["model"] for o in one]), Cell([o["kl"]["copy"] for o in one]),
                                     Cell([o["kl"]["gain"] for o in one]),
                                     # evaluations written before the "mean" reference leave it blank
                                     Cell([o["kl"]["mean"] for o in one if "mean" in o["kl"]]),
                                     Cell([o["kl"]["gain_over_mean"] for o in one if "mean" in o["kl"]]),
                                     Cell([o["flow"]["drift_share"] for o in one if "flow" in o]),
                                     Cell([o["flow"]["kick_share"] for o in one if "flow" in o]),
                                     # evaluations written before flow_r2 leave these blank
                                     Cell([o["flow"]["drift_r2"] for o in one if "drift_r2" in o.get("flow", {})]),
                                     Cell([o["flow"]["kick_r2"] for o in one if "kick_r2" in o.get("flow", {})])]
                     + [Cell([o["readout_r2"][src][g] for o in one]) for src in ("latent", "deter")
                        for g in ("position", "momentum")]))
    return Table("Does the prior predict? One-step KL against the copy and mean priors, and what the filtered state holds",
                 ["task", "method"], ["KL model", "KL copy", "gain", "KL mean", "gain over mean", "drift share",
                                      "kick share", "drift R²", "kick R²", "R² latent: position", "R² latent: momentum",
                                      "R² h: position", "R² h: momentum"], rows, digits=3,
                 note="KL(posterior_t || prior_t) in nats per step along the evaluation episodes, for the learned "
                      "prior and for the prior that predicts no change (`hold`); gain = copy - model, ~0 or below "
                      "for a prior that has learned nothing beyond \"the state stays\"; KL mean is the best "
                      "constant prior's (the average posterior, `average`), gain over mean = mean - model. drift "
                      "and kick share: the prior's |dt dH/dp| and |dt dH/dq| over the changes of q and p that the "
                      "filter sees (~0 drift: holds still; ~0 kick with ~1 drift: a free particle, no force turns "
                      "it). drift and kick R²: how much of those changes, direction included, the explicit Euler step "
                      "explains (the kick with g(q) a). R² latent/h: held-out ridge read-out "
                      "of the bodies' positions and of the momenta from the filtered latent (slot means; for the "
                      "RSSM, h and the categoricals) and from h alone (docs/evaluation.md).")


def energy_table(runs: list[Run]) -> Table | None:
    sel = [r for r in _fits(runs) if "energy" in r.eval]
    if not sel:
        return None
    rows = []
    for (task, label), rs in _by_task_label(sel):
        t8 = [r.eval["energy"]["table8"] for r in rs]
        rows.append(([task, label], [Cell([r.eval["probe"]["pearson"] for r in rs if "probe" in r.eval]),
                                     Cell([t["euler"]["sigma_h"] for t in t8]),
                                     Cell([t["leapfrog"]["sigma_h"] for t in t8])]))
    return Table("Learned energy: Pearson(H_phi, true energy) along real episodes, and the drift σ_H of a "
                 "zero-action rollout", ["task", "method"], ["Pearson(H, E)", "σ_H Euler", "σ_H leapfrog"], rows,
                 digits=4, note="Pearson is pooled over the evaluation episodes (random actions). σ_H: std over "
                                "100 imagined steps of H_phi, mean over starts.")


def long_horizon_table(runs: list[Run]) -> Table | None:
    """VPT, Pearson(H, E), the relative H drift and the polynomial read-out R^2 per task and
    method (issue 41); runs evaluated before these metrics existed are left out."""
    sel = [r for r in _fits(runs) if "vpt" in r.eval]
    if not sel:
        return None
    rows = []
    for (task, label), rs in _by_task_label(sel):
        v = [r.eval["vpt"] for r in rs]
        step = lambda vals: DigitsCell(vals, digits=1)                      # noqa: E731
        cells = [step([x["model"]["median"] for x in v]), step([x["model"]["iqr"] for x in v])]
        for ref in ("copy", "mean_frame"):   # the same episodes for every run of a task: one value
            cells += [step([v[0]["references"][ref]["median"]]), step([v[0]["references"][ref]["iqr"]])]
        cells += [step([x["cap"] for x in v]), DigitsCell([x["truth_mean_sq"] for x in v], digits=4),
                  DigitsCell([r.eval["probe"]["pearson"] for r in rs if "probe" in r.eval]),
                  DigitsCell([r.eval["h_drift"]["ratio"] for r in rs if "h_drift" in r.eval], digits=4),
                  DigitsCell([r.eval["poly_readout"]["position"] for r in rs if "poly_readout" in r.eval]),
                  DigitsCell([r.eval["poly_readout"]["momentum"] for r in rs if "poly_readout" in r.eval])]
        rows.append(([task, label], cells))
    v0 = sel[0].eval
    drift = next((r.eval["h_drift"]["steps"] for r in sel if "h_drift" in r.eval), None)
    degree = next((r.eval["poly_readout"]["degree"] for r in sel if "poly_readout" in r.eval), None)
    return Table("Long horizons and what the latent holds: valid prediction time, Pearson(H_phi, E), H drift, "
                 "polynomial read-out", ["task", "method"],
                 ["VPT", "VPT IQR", "VPT copy (ref.)", "copy IQR", "VPT mean frame (ref.)", "mean frame IQR",
                  "cap", "mean(truth²)", "Pearson(H, E)", "H drift / spread", "poly R² position",
                  "poly R² momentum"], rows, digits=3,
                 note=f"VPT (Botev et al. 2021): predicted steps after {v0['vpt']['context']} context frame(s) before the "
                      f"first frame with e_t = MSE / mean(truth²) > {v0['vpt']['threshold']:g}, median and interquartile "
                      "range over the windows (mean ± std over seeds); the cap is the windows' length, so a VPT equal "
                      "to it is a lower bound. mean(truth²) is e_t's denominator: it depends on the background (dark "
                      "frames ≈ 0.025, grey ≈ 0.25), so the threshold is not comparable across backgrounds. "
                      "Pearson: H_φ of the filtered states along the evaluation episodes against the true energy. "
                      f"H drift / spread: std over time of H_φ along a {drift}-step zero-action open loop, mean over "
                      "starts, over the std of H_φ across those start states (blank without H_φ). poly R²: held-out "
                      f"R² of a degree-{degree} polynomial ridge read-out from the PCA'd latent to positions and "
                      "momenta (docs/evaluation.md).")


# ----------------------------------------------------------------------------- adaptation
def read_curve(run: Run) -> list[dict]:
    rows = []
    file = run.path / "curve.jsonl"
    if file.exists():
        for line in file.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def adaptation_curves(runs: list[Run]) -> dict:
    """{(task, variant): {label: {"updates": [...], metric: (seeds, points)}}} over common points."""
    out: dict = defaultdict(dict)
    for (task, variant, label), rs in _by([r for r in runs if r.phase == "adapt"], "task", "variant", "label").items():
        curves = [read_curve(r) for r in rs]
        curves = [c for c in curves if c]
        if not curves:
            continue
        steps = sorted(set.intersection(*[{row["updates"] for row in c} for c in curves]))
        entry = {"updates": steps, "seeds": len(curves)}
        for metric in ("foreground_mse_h16", "state_rmse_h16", "position_error_h16", "copy/foreground_mse_h16"):
            if all(metric in c[0] for c in curves):
                entry[metric] = np.array([[{row["updates"]: row for row in c}[s][metric] for s in steps] for c in curves])
        out[(task, variant)][label] = entry
    return out


def updates_to_reach(updates: list[int], values: np.ndarray, target: float) -> int | None:
    """First update count at which the seed-mean curve is at or below `target` (None: never)."""
    for u, v in zip(updates, values.mean(0)):
        if v <= target:
            return int(u)
    return None


def adaptation_table(curves: dict) -> tuple[Table | None, dict]:
    rows, reach = [], {}
    for (task, variant), by_label in sorted(curves.items()):
        ref = next((e for lab, e in by_label.items() if lab.startswith("DreamerV3")), None)
        target = float(ref["foreground_mse_h16"].mean(0)[-1]) if ref is not None and "foreground_mse_h16" in ref else math.nan
        for label, e in sorted(by_label.items(), key=lambda kv: label_order(kv[0])):
            fg = e.get("foreground_mse_h16")
            st = e.get("state_rmse_h16")
            n = None if fg is None or math.isnan(target) else updates_to_reach(e["updates"], fg, target)
            reach[(task, variant, label)] = {"updates_to_reach": n, "target": target, "last": e["updates"][-1]}
            rows.append(([task, variant, label, "–" if n is None else str(n)], [
                Cell(list(fg[:, 0]) if fg is not None else []), Cell(list(fg[:, -1]) if fg is not None else []),
                Cell(list(st[:, 0]) if st is not None else []), Cell(list(st[:, -1]) if st is not None else [])]))
    if not rows:
        return None, reach
    return Table("Offline adaptation to the changed physics: fg MSE and state RMSE at H = 16 before and after",
                 ["task", "variant", "method (mode)", "updates to DreamerV3's final fg MSE"],
                 ["fg MSE at 0", "fg MSE at end", "state RMSE at 0", "state RMSE at end"], rows, digits=3,
                 note="Scored every train.curve_every updates on fresh episodes of the variant (fg MSE from 5 "
                      "context frames, the state read-out from one), mean ± std over seeds. '–' in the updates "
                      "column: the seed-mean curve never reached it; 0: it was already there before adapting."), reach


def adaptation_figures(curves: dict, out: Path) -> list[Path]:
    files = []
    for (task, variant), by_label in sorted(curves.items()):
        for metric, name in (("foreground_mse_h16", "foreground MSE"), ("state_rmse_h16", "state RMSE")):
            series = {f"{lab} (n={e['seeds']})": (np.array(e["updates"]), e[metric].mean(0), e[metric].std(0))
                      for lab, e in sorted(by_label.items(), key=lambda kv: label_order(kv[0])) if metric in e}
            if series:
                f = out / f"adapt_{safe_name(task)}_{safe_name(variant)}_{metric.split('_h')[0]}.png"
                bands_png(f, series, f"{task} {variant}: {name} at H = 16 vs fine-tuning updates (mean ± std)",
                          xlabel="fine-tuning updates", ylabel=name)
                files.append(f)
    return files


# ----------------------------------------------------------------------------- targets
def _mean(runs, label, task, get):
    vals = [get(r) for r in runs if r.label == label and r.task == task]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else math.nan


def check_targets(runs: list[Run], reach: dict, key: str = "prediction_context") -> list[dict]:
    """The probe study's targets, each {target, met (bool or None: not measured), detail}."""
    fits = _fits(runs)
    out = []
    tasks = sorted({r.task for r in fits})
    pick = lambda k, score, h: (lambda r: r.eval.get(k, {}).get(score, {}).get(h))  # noqa: E731
    base = lambda t: t.partition("?")[0]  # noqa: E731  (probe:spring?params=dm is the spring)
    for task in [t for t in tasks if base(t) in ("probe:pendulum", "probe:spring")]:
        for label in ("DreamerV3", "DreamSAC"):
            for k in ("prediction_context", "prediction"):
                sel = [r for r in fits if r.task == task and r.label == label and k in r.eval]
                if not sel:
                    continue
                refs = sel[0].eval[k]["references"]
                ctx = sel[0].eval[k].get("context", 1)
                name = f"{label} beats copy and mean frame at H=16 on {task} ({ctx} frame context)"
                if "16" not in refs["copy"]["foreground_mse"]:
                    out.append({"target": name, "met": None, "detail": "not evaluated at H=16"})
                    continue
                parts, ok = [], True
                for score in ("position_error", "foreground_mse"):
                    m = _mean(fits, label, task, pick(k, score, "16"))
                    best_ref = min(refs["copy"][score]["16"], refs["mean_frame"][score]["16"])
                    ok &= m < best_ref
                    parts.append(f"{score} {m:.3f} vs best reference {best_ref:.3f}")
                    if score in refs.get("mean_position", {}):  # not part of the target; shown beside it
                        parts.append(f"(mean position {refs['mean_position'][score]['16']:.3f})")
                out.append({"target": name, "met": bool(ok), "detail": "; ".join(parts)})
        for h in ("100", "200"):
            parts, ok, have = [], True, True
            for score, get in (("position_error", pick(key, "position_error", h)),
                               ("foreground_mse", pick(key, "foreground_mse", h)),
                               ("state_rmse", lambda r: r.eval.get("state_readout", {}).get("model", {}).get(h))):
                a, b = _mean(fits, "DreamSAC", task, get), _mean(fits, "DreamerV3", task, get)
                have &= not (math.isnan(a) or math.isnan(b))
                ok &= a < b
                parts.append(f"{score} {a:.3f} vs {b:.3f}")
            out.append({"target": f"DreamSAC below DreamerV3 at H={h} on {task}", "met": bool(ok) if have else None,
                        "detail": "; ".join(parts)})
    for name, bound in (("probe:spring", 0.9), ("probe:pendulum", 0.8)):
        for task in [t for t in tasks if base(t) == name] or [name]:
            p = _mean(fits, "DreamSAC", task, lambda r: r.eval.get("probe", {}).get("pearson"))
            out.append({"target": f"|Pearson(H_phi, E)| >= {bound} on {task} (DreamSAC)",
                        "met": None if math.isnan(p) else abs(p) >= bound, "detail": f"{p:.3f}"})
    for task in tasks:
        sel = [r for r in fits if r.task == task and r.label == "DreamSAC" and "energy" in r.eval]
        if sel:
            e = np.mean([r.eval["energy"]["table8"]["euler"]["sigma_h"] for r in sel])
            lf = np.mean([r.eval["energy"]["table8"]["leapfrog"]["sigma_h"] for r in sel])
            out.append({"target": f"σ_H leapfrog below Euler on {task} (DreamSAC)", "met": bool(lf < e),
                        "detail": f"{lf:.2e} vs {e:.2e}"})
    for (task, variant, label), r in sorted(reach.items()):
        if label.startswith("DreamSAC") and "finetune-h" in label:
            n, last = r["updates_to_reach"], r["last"]
            out.append({"target": f"{label} reaches DreamerV3's fine-tuned fg MSE in at most half the updates "
                                  f"({task} {variant})",
                        "met": n is not None and n <= last / 2,
                        "detail": f"reached at {n} of {last} updates (target {r['target']:.3f})" if n is not None
                        else f"not reached in {last} updates (target {r['target']:.3f})"})
    return out


# ----------------------------------------------------------------------------- page
def _figures(runs: list[Run], figs: Path) -> list[tuple[str, Path]]:
    """One seed per task and method: its prediction strips, H-vs-energy scatter and H curves,
    copied into the report's folder (so the committed report does not point into runs/)."""
    shown = []
    for (task, label), rs in _by_task_label(_fits(runs)):
        r = min(rs, key=lambda r: r.seed)
        for name, what in (("context_prediction.png", "prediction from 5 frames (top truth, bottom model)"),
                           ("prediction.png", "prediction from 1 frame"),
                           ("probe_energy.png", "learned H vs true energy"), ("energy.png", "H over imagined time"),
                           ("vpt_error.png", "e_t per predicted step on the long VPT windows (median), with the references")):
            src = r.path / "eval" / name
            if src.exists():
                dst = figs / f"{safe_name(task)}_{safe_name(label)}_{name}"
                shutil.copyfile(src, dst)
                shown.append((f"{task}, {label} (seed {r.seed}): {what}", dst))
    return shown


def normalise(runs: list[Run]) -> list[Run]:
    """Runs made by hand (no job.json from the sweep) described as the sweep would: an offline
    fit is labelled by its method alone ("DreamSAC", not "DreamSAC+Policy"), and a `fit --from`
    run is phase "adapt", labelled "<method> (<mode>)"."""
    for r in runs:
        if (r.path / "job.json").exists() or not (r.path / "offline.json").exists():
            continue
        cfg = yaml.safe_load((r.path / "config.yaml").read_text()) or {}
        r.label = r.label.replace("+Policy", "")
        mode = (cfg.get("adapt") or {}).get("mode", "none")
        if mode != "none":
            r.phase, r.label = "adapt", f"{r.label.split(' ')[0]} ({mode})"
    return runs


def build_probe_report(roots: list[Path], out: Path, title: str = "Physics probes: offline world models") -> dict:
    runs = normalise(load_runs(roots))
    out.mkdir(parents=True, exist_ok=True)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    tasks = sorted({r.task for r in _fits(runs)})
    tables = []
    for task in tasks:
        tables += [t for t in (prediction_table(runs, task, "prediction_context"),
                               prediction_table(runs, task, "prediction")) if t is not None]
    tables += [t for t in (one_step_table(runs), energy_table(runs), long_horizon_table(runs)) if t is not None]
    curves = adaptation_curves(runs)
    at, reach = adaptation_table(curves)
    if at is not None:
        tables.append(at)
    curve_figs = adaptation_figures(curves, figs)
    targets = check_targets(runs, reach)
    shown = _figures(runs, figs)
    verdict = lambda t: "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")  # noqa: E731
    seeds = sorted({r.seed for r in _fits(runs)})
    md = [f"# {md_escape(title)}", "", f"{len(_fits(runs))} fitted world models ({len(tasks)} probes, seeds "
          f"{', '.join(map(str, seeds))}) and {sum(r.phase == 'adapt' for r in runs)} adaptation runs.", "",
          "## Targets", "", "| target | verdict | numbers |", "|---|---|---|"]
    md += [f"| {md_escape(t['target'])} | {verdict(t)} | {md_escape(t['detail'])} |" for t in targets]
    md += [""] + [t.markdown() for t in tables]
    md += ["## Adaptation curves", ""] + [f"![{md_escape(f.name)}](figures/{f.name})" for f in curve_figs]
    md += ["", "## Figures (lowest seed of each method)", ""]
    md += [f"**{md_escape(cap)}**\n\n![{md_escape(p.name)}](figures/{p.name})\n" for cap, p in shown]
    atomic_write_text(out / "report.md", "\n".join(md) + "\n")
    rows = "".join(f"<tr><td>{html.escape(t['target'])}</td><td>{verdict(t)}</td><td>{html.escape(t['detail'])}</td></tr>"
                   for t in targets)
    body = [f"<h1>{html.escape(title)}</h1>", "<h2>Targets</h2><table><thead><tr><th>target</th><th>verdict</th>"
            f"<th>numbers</th></tr></thead><tbody>{rows}</tbody></table>"]
    body += [t.html() for t in tables] + ["<h2>Adaptation curves</h2>"] + [img_tag(f) for f in curve_figs]
    body += ["<h2>Figures (lowest seed of each method)</h2>"] + [f"<h4>{html.escape(c)}</h4>{img_tag(p)}" for c, p in shown]
    atomic_write_text(out / "report.html", f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
                                           f"</title><style>{CSS}</style></head><body>{''.join(body)}</body></html>")
    summary = {"targets": targets, "tables": [t.title for t in tables],
               "runs": [{"path": str(r.path), "label": r.label, "phase": r.phase, "task": r.task, "seed": r.seed,
                         "variant": r.variant} for r in runs]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    return summary
