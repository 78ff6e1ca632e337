"""The report of ``lbds bench``: results.json, Markdown tables, ROC plots and index.html.

Layout of the report folder::

    results.json            every score (below) and the run's information
    tables.md               Tables 5.1/5.2 of the thesis: per detector, one row per split with the
                            methods ordered best to worst by FD-AROC; then MinDist, quality, timing
    roc/<split>_<det>.png   mean ROC per split and detector, one curve per method
    samples/<split>_<m>.png the first frame of the split before (blurred, sharp) and after
                            each method
    index.html              the tables, plots and samples on one page (no external resources)
    .cache/                 one JSON file per work unit (lbds.tools.benchmark)

``results.json``: ``{"run": {...}, "splits": {split: {"path", "name", "source", "frames",
"blur_px", "detectors": {detector: {method: {"fd_aroc", "fd_aroc_std", "min_dist", "psnr",
"ssim", "ncc", "seconds_per_frame", "frames", "roc": {"fpr": [...], "tpr": [...]}}}}}}}``;
FD-AROC and MinDist are means over the frames, the ROC the mean (FPR, TPR) at each threshold of
``run.thresholds``, quality metrics means over the frames with a sharp reference (null without).
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from lbds.schemas.outputs import atomic_output, create_folder, write_text
from lbds.tools.plots import save_figure

__all__ = ["build_results", "markdown_tables", "write_report"]

log = logging.getLogger(__name__)

QUALITY = ("psnr", "ssim", "ncc")


def _mean(values: Sequence[float | None]) -> float | None:
    kept = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(kept)) if kept else None


def build_results(
    units: Sequence[Mapping[str, Any]],
    info: Mapping[str, Mapping[str, Any]],
    run: Mapping[str, Any],
) -> dict[str, Any]:
    """Aggregate unit results into the ``results.json`` document.

    Args:
        units: the results of :func:`lbds.tools.benchmark.run_unit`.
        info: per split label, the information :func:`lbds.tools.benchmark.plan_units` gathered.
        run: the run's information (methods, detectors, thresholds, …).

    Returns:
        The document (module docstring).
    """
    rows: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for unit in units:
        rows.setdefault((unit["split"], unit["method"]), []).extend(unit["frames"])
    splits: dict[str, Any] = {}
    for label, meta in info.items():
        blur = [b for seq in meta["sequences"].values() for b in seq["blur_px"]]
        entry: dict[str, Any] = {
            "path": meta["path"],
            "name": meta["name"],
            "source": meta["source"],
            "frames": len(blur),
            "blur_px": _mean(blur),
            "detectors": {},
        }
        for detector in run["detectors"]:
            per_method: dict[str, Any] = {}
            for method in run["methods"]:
                frames = rows.get((label, method), [])
                scored = [f["detectors"][detector] for f in frames if f["detectors"][detector]]
                aroc = [s["fd_aroc"] for s in scored]
                cell: dict[str, Any] = {
                    "fd_aroc": _mean(aroc),
                    "fd_aroc_std": float(np.std(aroc)) if aroc else None,
                    "min_dist": _mean([s["min_dist"] for s in scored]),
                }
                for metric in QUALITY:
                    cell[metric] = _mean([f.get(metric) for f in frames])
                cell["seconds_per_frame"] = _mean([f["seconds"] for f in frames])
                cell["frames"] = len(scored)
                cell["roc"] = (
                    {
                        "fpr": np.mean([s["fpr"] for s in scored], axis=0).round(6).tolist(),
                        "tpr": np.mean([s["tpr"] for s in scored], axis=0).round(6).tolist(),
                    }
                    if scored
                    else None
                )
                per_method[method] = cell
            entry["detectors"][detector] = per_method
        splits[label] = entry
    return {"run": dict(run), "splits": splits}


def ranked(cells: Mapping[str, Mapping[str, Any]], metric: str) -> list[tuple[str, float]]:
    """(method, value) pairs ordered best to worst (FD-AROC, SSIM, … high; MinDist low)."""
    pairs = [(m, c[metric]) for m, c in cells.items() if c.get(metric) is not None]
    low_is_best = metric in ("min_dist", "seconds_per_frame")
    return sorted(pairs, key=lambda p: p[1] if low_is_best else -p[1])


def _label(run: Mapping[str, Any], method: str) -> str:
    return str(run.get("method_labels", {}).get(method, method))


def _ranking_table(
    document: Mapping[str, Any], detector: str, metric: str, digits: int = 4
) -> list[list[str]]:
    run = document["run"]
    n = len(run["methods"])
    rows = [["Split", "blur px", *[str(i + 1) for i in range(n)]]]
    for label, entry in document["splits"].items():
        cells = entry["detectors"][detector]
        order = ranked(cells, metric)
        row = [label, f"{entry['blur_px']:.1f}" if entry["blur_px"] is not None else "–"]
        row += [f"{_label(run, m)} {v:.{digits}f}" for m, v in order]
        row += ["–"] * (n - len(order))
        rows.append(row)
    return rows


def _method_table(document: Mapping[str, Any], metric: str, fmt: str) -> list[list[str]]:
    run = document["run"]
    rows = [["Split", *[_label(run, m) for m in run["methods"]]]]
    first = run["detectors"][0]
    for label, entry in document["splits"].items():
        cells = entry["detectors"][first]
        row = [label]
        for m in run["methods"]:
            v = cells[m].get(metric)
            row.append("–" if v is None else format(v, fmt))
        rows.append(row)
    return rows


def _tables(document: Mapping[str, Any]) -> list[tuple[str, list[list[str]]]]:
    out: list[tuple[str, list[list[str]]]] = []
    for detector in document["run"]["detectors"]:
        out.append(
            (
                f"FD-AROC with {detector} (ordered from best to worst)",
                _ranking_table(document, detector, "fd_aroc"),
            )
        )
        out.append(
            (
                f"MinDist with {detector} (ordered from best to worst)",
                _ranking_table(document, detector, "min_dist"),
            )
        )
    out.append(("PSNR against the sharp frame, dB", _method_table(document, "psnr", ".2f")))
    out.append(("SSIM against the sharp frame", _method_table(document, "ssim", ".4f")))
    out.append(("NCC against the sharp frame (eq. 3.3)", _method_table(document, "ncc", ".4f")))
    out.append(
        ("Deblurring time, seconds per frame", _method_table(document, "seconds_per_frame", ".4f"))
    )
    info = document["run"].get("method_info")
    if info:  # what each column is: reports merged by hand stay comparable
        rows = [["Method", "Name", "Track", "Version", "Parameters", "From"]]
        for name, m in info.items():
            params = ", ".join(f"{k}={v}" for k, v in m["params"].items()) or "-"
            rows.append([m["label"], name, m["track"], m["version"], params, m["origin"]])
        out.append(("Methods", rows))
    return out


def _markdown(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def markdown_tables(document: Mapping[str, Any]) -> str:
    """The tables of the report as Markdown (the thesis's Tables 5.1/5.2 form first)."""
    run = document["run"]
    parts = [
        "# lbds bench",
        "",
        f"lbds {run['lbds_version']}, {run['created']}; methods {', '.join(run['methods'])}; "
        f"detectors {', '.join(run['detectors'])}; {run['units']} work units "
        f"({run['units_computed']} computed, {run['units_cached']} cached) in "
        f"{run['seconds']:.1f} s.",
    ]
    for title, rows in _tables(document):
        parts += ["", f"## {title}", "", _markdown(rows)]
    return "\n".join(parts) + "\n"


def _plot_roc(document: Mapping[str, Any], label: str, detector: str, path: Path) -> None:
    run = document["run"]
    cells = document["splits"][label]["detectors"][detector]
    fig, ax = plt.subplots(figsize=(5, 4.2), dpi=100)
    for method in run["methods"]:
        roc = cells[method]["roc"]
        if roc is None:
            continue
        fpr = np.asarray(roc["fpr"])
        tpr = np.asarray(roc["tpr"])
        order = np.lexsort((tpr, fpr))
        ax.plot(
            fpr[order],
            tpr[order],
            marker=".",
            markersize=3,
            label=f"{_label(run, method)} ({cells[method]['fd_aroc']:.3f})",
        )
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("FPR = FP / (TP + FP)")
    ax.set_ylabel("TPR = TP / (TP + FN)")
    ax.set_title(f"{label}, {detector}: ROC (FD-AROC)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, option="report", dpi=100)


def _write_samples(units: Sequence[Mapping[str, Any]], out: Path) -> dict[str, dict[str, str]]:
    """Thumbnails as PNG files; per split label, {"blurred"|"sharp"|method: relative path}."""
    folder = out / "samples"
    create_folder(folder)
    samples: dict[str, dict[str, str]] = {}
    for unit in units:
        sample = unit.get("sample")
        if not sample:
            continue
        label = unit["split"]
        entry = samples.setdefault(label, {})
        pictures = {unit["method"]: sample["restored"]}
        if "blurred" not in entry:
            pictures["blurred"] = sample["blurred"]
        if sample.get("sharp") and "sharp" not in entry:
            pictures["sharp"] = sample["sharp"]
        for name, data in pictures.items():
            path = folder / f"{label}_{name}.png"
            with atomic_output(path, label="report") as temporary:
                temporary.write_bytes(base64.b64decode(data))
            entry[name] = f"samples/{path.name}"
    return samples


def _html_table(title: str, rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows[1:]
    )
    return f"<h3>{html.escape(title)}</h3><table><tr>{head}</tr>{body}</table>"


_STYLE = """
body { font-family: sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; margin-bottom: 1.5em; font-size: 0.9em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: left; }
th { background: #eee; }
figure { display: inline-block; margin: 0.3em; text-align: center; }
figcaption { font-size: 0.85em; }
img { image-rendering: pixelated; }
"""


def _index_html(
    document: Mapping[str, Any], plots: Mapping[str, list[str]], samples: Mapping[str, Any]
) -> str:
    run = document["run"]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>lbds bench</title>",
        f"<style>{_STYLE}</style></head><body><h1>lbds bench</h1>",
        f"<p>lbds {html.escape(run['lbds_version'])}, {html.escape(run['created'])}: "
        f"{run['units']} work units ({run['units_computed']} computed, "
        f"{run['units_cached']} cached) in {run['seconds']:.1f} s "
        f"on {html.escape(str(run['scheduler']))}. "
        "Scores in <a href='results.json'>results.json</a>, tables in "
        "<a href='tables.md'>tables.md</a>.</p><h2>Tables</h2>",
    ]
    parts += [_html_table(title, rows) for title, rows in _tables(document)]
    parts.append("<h2>ROC curves</h2>")
    for label, files in plots.items():
        parts.append(f"<h3>{html.escape(label)}</h3>")
        parts += [f"<img src='{html.escape(f)}' alt='{html.escape(f)}'>" for f in files]
    parts.append("<h2>Sample frames, before and after deblurring</h2>")
    for label, entry in samples.items():
        parts.append(f"<h3>{html.escape(label)}</h3><div>")
        names = ["blurred", "sharp", *run["methods"]]
        for name in names:
            if name in entry:
                caption = name if name in ("blurred", "sharp") else _label(run, name)
                parts.append(
                    f"<figure><img src='{html.escape(entry[name])}' alt='{html.escape(caption)}'>"
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>"
                )
        parts.append("</div>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    document: Mapping[str, Any], units: Sequence[Mapping[str, Any]], out: Path
) -> list[Path]:
    """Write results.json, tables.md, the ROC PNGs, the sample PNGs and index.html.

    Args:
        document: :func:`build_results`'s document.
        units: the unit results (for the thumbnails).
        out: the report folder.

    Returns:
        The files written.
    """
    create_folder(out)
    files = [out / "results.json", out / "tables.md"]
    write_text(files[0], json.dumps(document, indent=1), label="report")
    write_text(files[1], markdown_tables(document), label="report")
    create_folder(out / "roc")
    plots: dict[str, list[str]] = {}
    for label in document["splits"]:
        for detector in document["run"]["detectors"]:
            path = out / "roc" / f"{label}_{detector}.png"
            _plot_roc(document, label, detector, path)
            plots.setdefault(label, []).append(f"roc/{path.name}")
            files.append(path)
    samples = _write_samples(units, out)
    files += [out / p for entry in samples.values() for p in entry.values()]
    index = out / "index.html"
    write_text(index, _index_html(document, plots, samples), label="report")
    files.append(index)
    log.info("report: %d files in %s", len(files), out)
    return files
