"""`dreamsac report RUN_DIR...`: the paper's tables and figures from evaluated runs.

Runs are found under each given directory (any folder with a checkpoint.pt). Each run is
described by its `job.json` (written by `dreamsac sweep`) or, failing that, by its config:

    label   DreamerV3+Policy (trained on the task), DreamerV3+Random/+RND/+ICM/+Plan2Explore,
            DreamSAC (symmetry exploration), DreamSAC+Random, ... and " w/o L_vr" / " w/o H_phi" /
            " w/o SAVi" for the ablations (Table 4)
    phase   pretrain | finetune | train;  task = env name;  variant = OOD variant or "" (ID)

Tables (mean +- std over seeds, best in bold):
    Table 1  open-loop prediction MSE per task and horizon (pretrained and trained runs)
    Table 8  sigma_H and MSE with Euler vs leapfrog (DreamSAC runs)
    Table 2  final evaluation return on OOD variants (finetune runs, and oracles on the test split)
    Table 3  the same in distribution (no variant)
    Table 4  ablations: DreamSAC and its "w/o" variants
Figures: learning curves (evaluation return vs agent steps, seed bands) per task and variant.
Writes OUT/report.md, OUT/report.html (self-contained: images inlined) and OUT/summary.json.
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from dreamsac.checkpoint import atomic_write_text
from dreamsac.config import upgrade_legacy
from dreamsac.evaluation.plots import bands_png

EXPLORE_LABELS = {"random": "+Random", "rnd": "+RND", "icm": "+ICM", "plan2explore": "+Plan2Explore",
                  "symmetry": ""}


# ----------------------------------------------------------------------------- runs
@dataclass
class Run:
    path: Path
    label: str
    phase: str
    task: str
    variant: str
    seed: int
    eval: dict | None = None
    curve: list[tuple[int, float]] = field(default_factory=list)
    final_return: float | None = None
    final_success: float | None = None


def describe(cfg: dict, run: Path) -> dict:
    """label, phase, task, variant and seed of a run from its resolved config."""
    method = "DreamSAC" if cfg["method"] == "dreamsac" else "DreamerV3"
    explore = cfg.get("explore", {}).get("kind", "none")
    adapt = cfg.get("adapt", {})
    if adapt.get("mode", "none") != "none":
        phase = "finetune"
        src = Path(adapt.get("source") or "")
        src_cfg = src.parent / "config.yaml"
        if src_cfg.exists():
            explore = (yaml.safe_load(src_cfg.read_text()) or {}).get("explore", {}).get("kind", "none")
    elif explore != "none":
        phase = "pretrain"
    else:
        phase = "train"
    label = method + ("+Policy" if explore == "none" else EXPLORE_LABELS.get(explore, f"+{explore}"))
    if adapt.get("mode") == "zero-shot":
        label += " 0-shot"
    d, scales = cfg.get("dreamsac", {}), cfg.get("model", {}).get("loss_scales", {})
    if cfg["method"] == "dreamsac":
        if scales.get("vr", 1) == 0:
            label += " w/o L_vr"
        variants = upgrade_legacy(cfg, saved=True).get("research", {}).get("variants", [])
        if d.get("hamiltonian") == "mlp" or {"black_box", "black_box_velocity"} & set(variants):
            label += " w/o H_phi"
        if d.get("encoder") == "cnn":
            label += " w/o SAVi"
    env = cfg.get("env", {})
    return {"label": label, "phase": phase, "task": env.get("name", "?"), "variant": env.get("variant") or "",
            "seed": int(cfg.get("seed", 0))}


def safe_name(text: str) -> str:
    """A file-name part from any text (a task, a variant): letters, digits, '-', '_' and '.'
    only, no leading dot, so it can never name a folder or leave the output folder."""
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", str(text)).strip("._") or "_"
    return name[:100]


def md_escape(text) -> str:
    """Text from a run (names, labels) for a Markdown table cell: no raw HTML, no cell breaks."""
    return html.escape(str(text)).replace("|", "\\|").replace("\n", " ")


def load_runs(roots: list[Path], warn=None) -> list[Run]:
    """Every run (a folder with checkpoint.pt and config.yaml) under the roots. A run folder
    whose files cannot be read is skipped with a warning naming it."""
    warn = warn or (lambda msg: print(msg, file=sys.stderr))
    runs = []
    for root in roots:
        if not root.exists():
            raise FileNotFoundError(f"{root} does not exist")
        for ckpt in sorted(root.rglob("checkpoint.pt")):
            path = ckpt.parent
            if not (path / "config.yaml").exists():
                continue
            try:
                cfg = yaml.safe_load((path / "config.yaml").read_text())
                if not isinstance(cfg, dict):
                    raise ValueError("config.yaml is not a mapping")
                info = describe(cfg, path)
                job = path / "job.json"
                if job.exists():
                    info.update({k: v for k, v in json.loads(job.read_text()).items() if k in info})
                info["seed"] = int(info["seed"])
                run = Run(path=path, **info)
                if (path / "eval" / "metrics.json").exists():
                    run.eval = json.loads((path / "eval" / "metrics.json").read_text())
                    if not isinstance(run.eval, dict):
                        raise ValueError("eval/metrics.json is not a mapping")
                _read_metrics(run)
            except (OSError, ValueError, TypeError, KeyError, yaml.YAMLError) as err:
                warn(f"dreamsac report: skipping {path}: {type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}")
                continue
            runs.append(run)
    if not runs:
        raise FileNotFoundError(f"no runs (folders with checkpoint.pt) under {', '.join(map(str, roots))}")
    return runs


def _read_metrics(run: Run) -> None:
    file = run.path / "metrics.jsonl"
    if not file.exists():
        return
    for line in file.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a crash: the rest is still usable
            continue
        if "eval/return_mean" in row:
            run.curve.append((int(row["step"]), float(row["eval/return_mean"])))
            run.final_return = float(row["eval/return_mean"])
            run.final_success = row.get("eval/success_rate", run.final_success)


# ----------------------------------------------------------------------------- tables
@dataclass
class Cell:
    values: list[float]
    bold: bool = False

    @property
    def mean(self) -> float:
        return float(np.mean(self.values)) if self.values else math.nan

    def text(self, digits: int) -> str:
        if not self.values:
            return "–"
        s = f"{self.mean:.{digits}f}"
        if len(self.values) > 1:
            s += f" ± {np.std(self.values, ddof=0):.{digits}f}"
        return s


@dataclass
class Table:
    title: str
    row_names: list[str]            # header of the row-label columns
    columns: list[str]
    rows: list[tuple[list[str], list[Cell]]]
    digits: int = 3
    note: str = ""

    def bold_best(self, lower: bool) -> "Table":
        for _, cells in self.rows:
            means = [c.mean for c in cells if c.values]
            if len(means) > 1:
                best = min(means) if lower else max(means)
                for c in cells:
                    c.bold = bool(c.values) and c.mean == best
        return self

    def markdown(self) -> str:
        head = "| " + " | ".join(md_escape(c) for c in self.row_names + self.columns) + " |"
        sep = "|" + "---|" * (len(self.row_names) + len(self.columns))
        lines = [f"### {self.title}", "", head, sep]
        for names, cells in self.rows:
            txt = [f"**{c.text(self.digits)}**" if c.bold else c.text(self.digits) for c in cells]
            lines.append("| " + " | ".join([md_escape(n) for n in names] + txt) + " |")
        if self.note:
            lines += ["", self.note]
        return "\n".join(lines) + "\n"

    def html(self) -> str:
        th = "".join(f"<th>{html.escape(c)}</th>" for c in self.row_names + self.columns)
        body = []
        for names, cells in self.rows:
            tds = "".join(f"<td>{html.escape(n)}</td>" for n in names)
            for c in cells:
                t = html.escape(c.text(self.digits))
                tds += f"<td><b>{t}</b></td>" if c.bold else f"<td>{t}</td>"
            body.append(f"<tr>{tds}</tr>")
        note = f"<p class='note'>{html.escape(self.note)}</p>" if self.note else ""
        return (f"<h3>{html.escape(self.title)}</h3><table><thead><tr>{th}</tr></thead>"
                f"<tbody>{''.join(body)}</tbody></table>{note}")


def _grid(runs, key_fn, value_fn) -> tuple[list, list[str], dict]:
    cells: dict = defaultdict(list)
    for r in runs:
        k, v = key_fn(r), value_fn(r)
        if k is not None and v is not None and not (isinstance(v, float) and math.isnan(v)):
            cells[(k, r.label)].append(v)
    rows = sorted({k for k, _ in cells})
    labels = sorted({lab for _, lab in cells}, key=label_order)
    return rows, labels, cells


def label_order(label: str):
    """Sort key of method labels: the baselines, then DreamSAC, then its ablations ("w/o ...")."""
    return ("DreamSAC" in label, "w/o" in label, label)


def table1(runs: list[Run]) -> Table | None:
    evaluated = [r for r in runs if r.eval and r.phase in ("pretrain", "train")]
    rows = []
    keys = sorted({(r.task, r.variant, int(h)) for r in evaluated for h in r.eval["prediction"]["horizons"]})
    labels = sorted({r.label for r in evaluated}, key=label_order)
    for task, variant, h in keys:
        cells = [Cell([r.eval["prediction"]["horizons"][str(h)] for r in evaluated
                       if (r.task, r.variant, r.label) == (task, variant, lab)
                       and str(h) in r.eval["prediction"]["horizons"]]) for lab in labels]
        rows.append(([task, variant or "–", str(h)], cells))
    if not rows:
        return None
    return Table("Table 1: open-loop prediction MSE (per pixel, [0, 1]; lower is better)",
                 ["task", "variant", "H"], labels, rows, digits=4,
                 note="Each run is scored on its own environment (variant and split).").bold_best(lower=True)


def table1b(runs: list[Run]) -> Table | None:
    """Blur-proof prediction scores (foreground MSE; on probes the position error) of every
    method beside the "copy" and "mean frame" references, which a model has to beat."""
    evaluated = [r for r in runs if r.eval and r.phase in ("pretrain", "train")
                 and "foreground_mse" in r.eval.get("prediction", {})]
    labels = sorted({r.label for r in evaluated}, key=label_order)
    rows = []
    metrics = (("foreground_mse", "fg MSE"), ("position_error", "position error"))
    keys = sorted({(r.task, r.variant, int(h)) for r in evaluated for h in r.eval["prediction"]["foreground_mse"]})
    for task, variant, h in keys:
        sel = lambda lab: [r for r in evaluated if (r.task, r.variant, r.label) == (task, variant, lab)]
        for key, name in metrics:
            have = [r for r in evaluated if (r.task, r.variant) == (task, variant) and key in r.eval["prediction"]]
            if not have:
                continue
            cells = [Cell([r.eval["prediction"][key][str(h)] for r in sel(lab) if key in r.eval["prediction"]])
                     for lab in labels]
            for ref in ("copy", "mean_frame"):
                cells.append(Cell([r.eval["prediction"]["references"][ref][key][str(h)] for r in have][:1]))
            rows.append(([task, variant or "–", str(h), name], cells))
    if not rows:
        return None
    return Table("Table 1b: blur-proof prediction scores and the references every model must beat (lower is better)",
                 ["task", "variant", "H", "score"], labels + ["copy (ref.)", "mean frame (ref.)"], rows, digits=4,
                 note="fg MSE: MSE on the pixels where truth or prediction leave the background; position error: "
                      "world units, a lost body counts as the image width (probes only). The references are the "
                      "same for every run of a task (fixed evaluation seed).").bold_best(lower=True)


def table8(runs: list[Run]) -> Table | None:
    rows = []
    groups = sorted({(r.task, r.variant, r.label) for r in runs if r.eval and "energy" in r.eval})
    for task, variant, label in groups:
        sel = [r.eval["energy"]["table8"] for r in runs if r.eval and "energy" in r.eval
               and (r.task, r.variant, r.label) == (task, variant, label)]
        mse_key = next(k for k in sel[0]["euler"] if k.startswith("mse"))
        for integ in ("euler", "leapfrog"):
            rows.append(([task, variant or "–", label, integ], [Cell([s[integ]["sigma_h"] for s in sel]),
                                                                Cell([s[integ][mse_key] for s in sel])]))
    if not rows:
        return None
    t = Table("Table 8: energy drift σ_H (zero-action rollout) and prediction MSE, Euler vs leapfrog",
              ["task", "variant", "method", "integrator"], ["σ_H", "MSE"], rows, digits=4)
    return t


def _reward(r: Run) -> float | None:
    if r.task.startswith("fetch:") and r.final_success is not None:
        return 100.0 * float(r.final_success)
    return r.final_return


def reward_table(runs: list[Run], title: str, kind: str) -> Table | None:
    """kind: "ood" (runs with a variant), "id" (without), "ablation" (DreamSAC and its w/o rows)."""
    sel = [r for r in runs if r.phase in ("finetune", "train")]
    if kind == "ablation":
        sel = [r for r in sel if r.label == "DreamSAC" or (r.label.startswith("DreamSAC w/o"))]
        if not any("w/o" in r.label for r in sel):
            return None
    else:
        sel = [r for r in sel if bool(r.variant) == (kind == "ood") and "w/o" not in r.label]
    rows_keys, labels, cells = _grid(sel, lambda r: (r.task, r.variant), _reward)
    if not rows_keys:
        return None
    rows = [([task, variant or "–"], [Cell(cells.get(((task, variant), lab), [])) for lab in labels])
            for task, variant in rows_keys]
    note = "Return of the final greedy evaluation of each run (Fetch: success rate in %)."
    return Table(title, ["task", "variant"], labels, rows, digits=1, note=note).bold_best(lower=False)


# ----------------------------------------------------------------------------- figures
def learning_curves(runs: list[Run], out: Path) -> list[Path]:
    groups = defaultdict(lambda: defaultdict(list))
    for r in runs:
        if r.phase in ("finetune", "train") and r.curve:
            groups[(r.task, r.variant)][r.label].append(r.curve)
    files = []
    for (task, variant), by_label in sorted(groups.items()):
        series = {}
        for label, curves in sorted(by_label.items(), key=lambda kv: label_order(kv[0])):
            steps = sorted(set.intersection(*[{s for s, _ in c} for c in curves]))
            if not steps:
                continue
            ys = np.array([[dict(c)[s] for s in steps] for c in curves])          # (seeds, steps)
            series[f"{label} (n={len(curves)})"] = (np.array(steps), ys.mean(0), ys.std(0))
        if series:
            name = f"curve_{safe_name(task)}{'_' + safe_name(variant) if variant else ''}.png"
            bands_png(out / name, series, f"{task} {variant or 'ID'}: evaluation return (mean ± std over seeds)")
            files.append(out / name)
    return files


def _rel(path: Path, roots: list[Path]) -> str:
    """A run's path relative to the folder it was found under (portable in a committed report)."""
    for root in roots:
        try:
            return str(path.resolve().relative_to(root.resolve().parent))
        except ValueError:
            continue
    return str(path)


def img_tag(path: Path) -> str:
    """A PNG file as an inline HTML <figure> (base64), captioned with its file name."""
    data = base64.b64encode(path.read_bytes()).decode()
    return f"<figure><img alt='{html.escape(path.name)}' src='data:image/png;base64,{data}'><figcaption>{html.escape(path.name)}</figcaption></figure>"


CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px}
th{background:#eee}figure{display:inline-block;margin:6px}img{max-width:520px}.note{font-size:12px;color:#555}"""


def build_report(roots: list[Path], out: Path, title: str = "DreamSAC report") -> dict:
    runs = load_runs(roots)
    out.mkdir(parents=True, exist_ok=True)
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    tables = [t for t in (table1(runs), table1b(runs), table8(runs),
                          reward_table(runs, "Table 2: OOD reward after adaptation (higher is better)", "ood"),
                          reward_table(runs, "Table 3: in-distribution reward (higher is better)", "id"),
                          reward_table(runs, "Table 4: ablations (higher is better)", "ablation"))
              if t is not None]
    curves = learning_curves(runs, figs)
    examples = []
    for label in sorted({r.label for r in runs}, key=label_order):
        r = next((r for r in runs if r.label == label and r.eval), None)
        if r is not None:
            for name in ("prediction.png", "energy.png", "tsne.png", "probe_energy.png"):
                if (r.path / "eval" / name).exists():
                    examples.append((f"{label} ({r.task}, seed {r.seed}, {r.phase})", r.path / "eval" / name))
    runs_table = "\n".join(f"| {md_escape(_rel(r.path, roots))} | {md_escape(r.label)} | {r.phase} | {md_escape(r.task)} | "
                           f"{md_escape(r.variant or '–')} | {r.seed} | {'yes' if r.eval else 'no'} |" for r in runs)
    md = [f"# {md_escape(title)}", "", f"{len(runs)} runs from {md_escape(', '.join(r.name for r in roots))}.", ""]
    md += [t.markdown() for t in tables]
    md += ["## Learning curves", ""] + [f"![{md_escape(f.name)}](figures/{f.name})" for f in curves]
    md += ["", "## Runs", "", "| run | label | phase | task | variant | seed | evaluated |",
           "|---|---|---|---|---|---|---|", runs_table, ""]
    atomic_write_text(out / "report.md", "\n".join(md) + "\n")
    body = [f"<h1>{html.escape(title)}</h1><p>{len(runs)} runs.</p>"] + [t.html() for t in tables]
    body += ["<h2>Learning curves</h2>"] + [img_tag(f) for f in curves]
    body += ["<h2>Evaluation figures (one run per method)</h2>"]
    body += [f"<h4>{html.escape(cap)}</h4>{img_tag(p)}" for cap, p in examples]
    page = f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title><style>{CSS}</style></head><body>{''.join(body)}</body></html>"
    atomic_write_text(out / "report.html", page)
    summary = {"runs": [{"path": str(r.path), "label": r.label, "phase": r.phase, "task": r.task,
                         "variant": r.variant, "seed": r.seed, "final_return": r.final_return,
                         "final_success": r.final_success,
                         "prediction": (r.eval or {}).get("prediction", {}).get("horizons")} for r in runs],
               "tables": [t.title for t in tables], "figures": [f.name for f in curves]}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
