"""The report of a study (``pilotdyn study-report``): statistics, table, figures, HTML.

From ``RESULTS.parquet`` of :func:`pilotdyn.studies.study.run_study`:

* per group (grid point x identification options) and parameter: the distribution of the
  error % over the group's cases (mean, standard deviation, median, 5th and 95th
  percentiles), the mean standard error in % of the imposed value, and the **coverage** of
  the 95 % intervals ``value ± 1.96 stderr``: the fraction of cases whose interval holds the
  imposed value, with its binomial standard error (a calibrated estimator gives 0.95);
* a table in the layout of the paper's Tables 14 and 16 (imposed, mean identified, error %
  mean ± sd, coverage), as text (``table.txt``), JSON (``summary.json``) and in the HTML;
* figures: ``errors.png`` (box plots of the error % per parameter and group) and
  ``coverage.png`` (coverage per parameter and group, with the 95 % target);
* ``report.html``: one self-contained page (figures inlined), written as every report page
  (:func:`pilotdyn.report.html.write_page`).
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

import numpy as np

from ..errors import PilotdynError
from ..io.files import atomic_path
from .html import write_page

__all__ = ["summarise_study", "format_study_table", "write_study_report", "Z95"]

#: two-sided 95 % quantile of the normal distribution
Z95 = 1.959963984540054
_OPTION_COLUMNS = ("route", "preload", "weights")


def _meta(path: Path) -> dict:
    import pyarrow.parquet as pq

    try:
        raw = pq.read_schema(path).metadata or {}
    except Exception as exc:  # pyarrow raises several kinds
        raise PilotdynError(f"{path}: not a readable Parquet file ({type(exc).__name__})") from None
    return {k.decode()[len("pilotdyn."):]: v.decode() for k, v in raw.items() if k.startswith(b"pilotdyn.")}


def _parameters(df) -> list[str]:
    return [c[:-len(".imposed")] for c in df.columns if c.endswith(".imposed")]


def summarise_study(df, grid_keys) -> dict:
    """Statistics of a study's results per group and parameter.

    Parameters
    ----------
    df : pandas.DataFrame
        The results (:func:`pilotdyn.studies.study.read_results`).
    grid_keys : sequence of str
        The grid's dotted keys (columns of ``df``) that, with the identification options,
        define the groups.

    Returns
    -------
    dict
        ``groups``: list of ``{"key": {column: value}, "label": str, "cases": int, "ok": int,
        "failed": int, "parameters": [{"parameter", "imposed", "value_mean", "n",
        "error_mean", "error_std", "error_median", "error_p05", "error_p95",
        "stderr_percent", "coverage", "coverage_se", "flagged"}]}``; ``coverage`` (per route
        and parameter, over all groups); ``failures`` (reason -> count); ``wall_time``
        (median and total, s).
    """
    # the grid's keys and the identification options the study compares (those it varies)
    keys = [k for k in grid_keys if k in df.columns] + [c for c in _OPTION_COLUMNS
                                                        if c in df.columns and df[c].nunique() > 1]
    params = _parameters(df)
    ok = df[df["status"] == "ok"] if len(df) else df
    groups = []
    for key, sub in (df.groupby(keys, sort=False, dropna=False) if keys else [((), df)]):
        key = key if isinstance(key, tuple) else (key,)
        kdict = {k: (v.item() if hasattr(v, "item") else v) for k, v in zip(keys, key)}
        good = sub[sub["status"] == "ok"]
        rows = [_parameter_stats(good, p) for p in params]
        groups.append({"key": kdict, "label": ", ".join(f"{k}={v}" for k, v in kdict.items()),
                       "cases": int(len(sub)), "ok": int(len(good)), "failed": int(len(sub) - len(good)),
                       "parameters": rows})
    coverage = []
    for route, sub in (ok.groupby("route", sort=False) if len(ok) else []):
        coverage.append({"route": route, "parameters": [_parameter_stats(sub, p) for p in params]})
    failures = {}
    if len(df):
        for reason in df.loc[df["status"] != "ok", "reason"]:
            failures[str(reason)] = failures.get(str(reason), 0) + 1
    wall = df["wall_time"].dropna().to_numpy(dtype=float) if "wall_time" in df.columns else np.array([])
    return {"groups": groups, "coverage": coverage, "failures": failures, "parameters": params,
            "group_keys": keys,
            "wall_time": {"median": float(np.median(wall)) if wall.size else None,
                          "total": float(wall.sum()) if wall.size else None}}


def _parameter_stats(good, p: str) -> dict:
    value = good[p].to_numpy(dtype=float) if p in good.columns else np.array([])
    imposed = good[f"{p}.imposed"].to_numpy(dtype=float) if len(value) else np.array([])
    stderr = good[f"{p}.stderr"].to_numpy(dtype=float) if len(value) else np.array([])
    err = good[f"{p}.error_percent"].to_numpy(dtype=float) if len(value) else np.array([])
    finite = np.isfinite(value) & np.isfinite(imposed) & np.isfinite(stderr)
    value, imposed, stderr, err = value[finite], imposed[finite], stderr[finite], err[finite]
    n = int(value.size)
    out = {"parameter": p, "n": n}
    if n == 0:
        return out | {k: None for k in ("imposed", "value_mean", "error_mean", "error_std", "error_median",
                                        "error_p05", "error_p95", "stderr_percent", "coverage",
                                        "coverage_se", "flagged")}
    covered = np.abs(value - imposed) <= Z95 * stderr
    cov = float(covered.mean())
    e = err[np.isfinite(err)]
    flags = good.loc[finite, f"{p}.flags"].fillna("") if f"{p}.flags" in good.columns else []
    with np.errstate(divide="ignore", invalid="ignore"):
        se_pct = 100.0 * stderr / np.abs(imposed)
    se_pct = se_pct[np.isfinite(se_pct)]
    return out | {"imposed": float(np.mean(imposed)), "value_mean": float(np.mean(value)),
                  "error_mean": float(e.mean()) if e.size else None,
                  "error_std": float(e.std(ddof=1)) if e.size > 1 else (0.0 if e.size else None),
                  "error_median": float(np.median(e)) if e.size else None,
                  "error_p05": float(np.percentile(e, 5)) if e.size else None,
                  "error_p95": float(np.percentile(e, 95)) if e.size else None,
                  "stderr_percent": float(np.mean(se_pct)) if se_pct.size else None,
                  "coverage": cov, "coverage_se": float(math.sqrt(cov * (1.0 - cov) / n)),
                  "flagged": int(sum(1 for f in flags if f))}


def _g(x, fmt=".3g"):
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def format_study_table(summary: dict) -> str:
    """The summary as text tables in the layout of the paper's Tables 14/16, one per group.

    Parameters
    ----------
    summary : dict
        Of :func:`summarise_study`.

    Returns
    -------
    str
        Per group: parameter, imposed, mean identified, error % mean ± sd, 5–95 % range,
        mean standard error %, coverage of the 95 % intervals, cases flagged.
    """
    lines = []
    for g in summary["groups"]:
        lines.append(f"{g['label'] or 'all cases'}: {g['ok']} of {g['cases']} cases ok")
        lines.append(f"{'parameter':<16}{'imposed':>10}{'identified':>12}{'error %':>20}{'5-95 %':>20}"
                     f"{'se %':>9}{'coverage':>10}{'flagged':>9}")
        for r in g["parameters"]:
            if not r.get("n"):
                lines.append(f"{r['parameter']:<16}  (no case)")
                continue
            err = f"{_g(r['error_mean'])} ± {_g(r['error_std'])}"
            rng = f"{_g(r['error_p05'])} .. {_g(r['error_p95'])}"
            lines.append(f"{r['parameter']:<16}{_g(r['imposed'], '.4g'):>10}{_g(r['value_mean'], '.4g'):>12}"
                         f"{err:>20}{rng:>20}{_g(r['stderr_percent']):>9}{_g(r['coverage'], '.2f'):>10}"
                         f"{r['flagged']:>9}")
        lines.append("")
    lines.append("coverage = fraction of the cases whose 95 % interval (value ± 1.96 se) holds the imposed "
                 "value (0.95 when the standard errors are calibrated); se % = mean standard error in % of "
                 "the imposed value; flagged = cases with a flag (poorly identifiable, non-physical, "
                 "correlated)")
    return "\n".join(lines)


def _figures(df, summary: dict, out: Path) -> list[tuple[Path, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = [p for p in summary["parameters"] if ".m0" not in p] or summary["parameters"]
    groups = [g for g in summary["groups"] if g["ok"]]
    figures = []
    if not params or not groups:
        return figures
    keys = summary["group_keys"]
    ncol = min(3, len(params))
    nrow = math.ceil(len(params) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 2.8 * nrow + 0.8), squeeze=False)
    labels = [g["label"].replace(", ", "\n") for g in groups]
    for ax, p in zip(axes.flat, params):
        data = []
        for g in groups:
            mask = np.ones(len(df), dtype=bool)
            for k, v in g["key"].items():
                mask &= (df[k].astype(str) == str(v)).to_numpy()
            sub = df[mask & (df["status"] == "ok").to_numpy()]
            e = sub[f"{p}.error_percent"].to_numpy(dtype=float)
            data.append(e[np.isfinite(e)])
        ax.boxplot(data, showfliers=True, whis=(5, 95))
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_title(p, fontsize=9)
        ax.set_ylabel("error %", fontsize=8)
        ax.set_xticks(range(1, len(groups) + 1), labels, fontsize=6, rotation=0)
        ax.tick_params(axis="y", labelsize=7)
    for ax in list(axes.flat)[len(params):]:
        ax.axis("off")
    fig.suptitle("Error % per parameter and group (box: quartiles, whiskers: 5th-95th percentile)", fontsize=10)
    fig.tight_layout()
    path = out / "errors.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    figures.append((path, "Error distributions per parameter and group (" + ", ".join(keys) + ")"))

    allp = summary["parameters"]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(allp) * max(1, len(groups)) ** 0.5 + 2),
                                    3.8 + 0.15 * len(groups)))
    width = 0.8 / len(groups)
    x = np.arange(len(allp))
    for i, g in enumerate(groups):
        cov = [r.get("coverage") for r in g["parameters"]]
        se = [r.get("coverage_se") for r in g["parameters"]]
        ax.bar(x + (i - (len(groups) - 1) / 2) * width, [c if c is not None else np.nan for c in cov], width,
               yerr=[s if s is not None else 0.0 for s in se], label=g["label"], capsize=1.5)
    ax.axhline(0.95, color="k", ls="--", lw=0.8, label="95 % (calibrated)")
    ax.set_ylim(0, 1.05)
    ax.set_xticks(x, allp, rotation=60, fontsize=7)
    ax.set_ylabel("coverage of 95 % intervals")
    ax.legend(fontsize=6, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.32))
    fig.tight_layout()
    path = out / "coverage.png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    figures.append((path, "Coverage of the 95 % intervals per parameter and group (error bar: binomial "
                          "standard error)"))
    return figures


def _html_body(summary: dict, meta: dict, n: int) -> str:
    e = html.escape
    parts = [f"<h1>Study {e(meta.get('study', ''))}</h1>",
             f"<p>{n} cases; study file {e(meta.get('study_source', ''))}; median wall time per case "
             f"{_g(summary['wall_time']['median'])} s (total {_g(summary['wall_time']['total'])} s of worker time)."
             "</p>"]
    for g in summary["groups"]:
        parts.append(f"<h2>{e(g['label'] or 'all cases')}</h2><p>{g['ok']} of {g['cases']} cases ok"
                     + (f", <span class='bad'>{g['failed']} failed</span>" if g["failed"] else "") + "</p>")
        parts.append("<table><tr><th class='l'>parameter</th><th>imposed</th><th>identified (mean)</th>"
                     "<th>error % mean</th><th>error % sd</th><th>5 %</th><th>95 %</th><th>se %</th>"
                     "<th>coverage</th><th>flagged</th></tr>")
        for r in g["parameters"]:
            bad = r.get("coverage") is not None and abs(r["coverage"] - 0.95) > 2 * max(r["coverage_se"], 0.01)
            parts.append(f"<tr><td class='l'>{e(r['parameter'])}</td><td>{_g(r.get('imposed'), '.4g')}</td>"
                         f"<td>{_g(r.get('value_mean'), '.4g')}</td><td>{_g(r.get('error_mean'))}</td>"
                         f"<td>{_g(r.get('error_std'))}</td><td>{_g(r.get('error_p05'))}</td>"
                         f"<td>{_g(r.get('error_p95'))}</td><td>{_g(r.get('stderr_percent'))}</td>"
                         f"<td class='{'bad' if bad else ''}'>{_g(r.get('coverage'), '.2f')}</td>"
                         f"<td>{r.get('flagged') if r.get('flagged') is not None else '–'}</td></tr>")
        parts.append("</table>")
    parts.append("<h2>Interval coverage per route</h2><table><tr><th class='l'>route</th><th class='l'>parameter"
                 "</th><th>cases</th><th>coverage</th><th>± (binomial se)</th></tr>")
    for c in summary["coverage"]:
        for r in c["parameters"]:
            parts.append(f"<tr><td class='l'>{e(c['route'])}</td><td class='l'>{e(r['parameter'])}</td>"
                         f"<td>{r['n']}</td><td>{_g(r.get('coverage'), '.3f')}</td>"
                         f"<td>{_g(r.get('coverage_se'), '.3f')}</td></tr>")
    parts.append("</table><p>Coverage: fraction of cases whose 95 % interval value ± 1.96 se holds the imposed "
                 "value; red where it differs from 0.95 by more than twice its binomial standard error.</p>")
    if summary["failures"]:
        parts.append("<h2>Failed cases</h2><table><tr><th class='l'>reason</th><th>cases</th></tr>")
        for reason, count in sorted(summary["failures"].items(), key=lambda kv: -kv[1]):
            parts.append(f"<tr><td class='l'>{e(reason)}</td><td>{count}</td></tr>")
        parts.append("</table>")
    return "\n".join(parts)


def write_study_report(results, out_dir) -> str:
    """Write the report of a study: ``summary.json``, ``table.txt``, PNG figures, ``report.html``.

    Parameters
    ----------
    results : str or Path
        ``RESULTS.parquet`` of ``pilotdyn study``.
    out_dir : str or Path
        Folder to write (created if missing; its other files are left alone).

    Returns
    -------
    str
        The text table (:func:`format_study_table`).

    Raises
    ------
    PilotdynError
        If the results cannot be read or hold no case.
    """
    from ..studies.study import read_results

    results = Path(results)
    if not results.is_file():
        raise PilotdynError(f"{results}: no such results file")
    meta = _meta(results)
    df = read_results(results)
    if not len(df):
        raise PilotdynError(f"{results}: holds no case")
    grid_keys = json.loads(meta.get("grid_keys", "[]"))
    summary = summarise_study(df, grid_keys)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise PilotdynError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    table = format_study_table(summary)
    figures = _figures(df, summary, out)
    with atomic_path(out / "summary.json") as tmp:
        tmp.write_text(json.dumps({"study": meta.get("study"), "cases": int(len(df)), **summary}, indent=1,
                                  default=float), encoding="utf-8")
    with atomic_path(out / "table.txt") as tmp:
        tmp.write_text(table + "\n", encoding="utf-8")
    write_page(out / "report.html", f"Study {meta.get('study', '')}", _html_body(summary, meta, len(df)), figures)
    return table
