"""The HTML reports: self-contained pages (figures inlined, no network), one page writer.

:func:`write_page` writes every page (``validate``'s and ``compare-laws``' ``report.html``
here, ``study-report``'s in :mod:`pilotdyn.report.study`): the same head, style, figures and
the check that the browser decoded them.
"""

from __future__ import annotations

import base64
import html
from pathlib import Path

from ..io.files import atomic_path
from ..model.linearization import Mode
from .text import MODE_ROW_TOLERANCE, mode_rows

__all__ = ["write_report", "write_comparison_report", "write_page"]

_STYLE = """
body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}.flag{color:#a00;font-weight:bold}
.bad{color:#a00}img{max-width:100%;border:1px solid #ddd}
"""


def _fmt(x, digits=5):
    if x is None:
        return "–"
    return f"{x:.{digits}g}"


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img class="figure" alt="{html.escape(alt)}" src="data:image/png;base64,{data}"/>' \
           f"<figcaption>{html.escape(alt)}</figcaption></figure>"


def write_report(path, result: dict, validation: dict, figures: list[tuple[Path, str]],
                 experiment_name: str) -> None:
    """Write ``report.html`` atomically.

    Parameters
    ----------
    path : str or Path
    result : dict
        The identification (RESULT.json content).
    validation : dict
        ``validation.json`` content.
    figures : list of (Path, str)
        PNG files and their captions, inlined as data URIs.
    experiment_name : str
    """
    rows = []
    for p in result["parameters"]:
        coord = "" if p["coordinate"] == "all" else p["coordinate"]
        flags = ", ".join(p["flags"])
        if p.get("correlated_with"):
            flags += " (" + ", ".join(f"{k} {v:+.2f}" for k, v in p["correlated_with"].items()) + ")"
        rows.append(
            f'<tr><td class="l">{p["joint"]}</td><td class="l">{p["name"]}{("_" + coord) if coord else ""}</td>'
            f'<td class="l">{html.escape(p["unit"])}</td><td>{_fmt(p.get("imposed"))}</td>'
            f'<td>{_fmt(p["value"])}</td><td>{_fmt(p["stderr"], 2)}</td>'
            f'<td>{_fmt(p.get("error_percent"), 3)}</td><td class="l flag">{html.escape(flags)}</td></tr>')
    dp = result.get("damping_power")
    dissipation = ""
    if dp is not None:
        ref = (f"; imposed {_fmt(dp['imposed'])} W, error {_fmt(dp.get('error_percent'), 3)} %"
               if dp.get("imposed") is not None else "")
        dissipation = (f"<p>Power dissipated by the identified dampings along the record: "
                       f"<b>{_fmt(dp['value'])} W</b> ± {_fmt(dp['stderr'], 2)} W{ref}. Dampings flagged "
                       f"<i>correlated</i> are not told apart by the record; this combination is.</p>")
    pole_rows = []
    poles = validation.get("poles", {})
    linear = validation.get("linear_modes", {})
    cols = [k for k in ("imposed", "measured", "identified") if k in poles]
    lin_cols = [k for k in ("imposed", "identified") if k in linear]
    groups = [poles[k] for k in cols] + [linear[k] for k in lin_cols]
    # rows: the linearised modes of the imposed law (else of the identified one, else the
    # first model's poles); every column paired with them (mode_rows, match_modes)
    ref = (groups[len(cols)] if lin_cols else groups[0] if groups else [])
    row_source = (f"modes of the linearised mechanism with the {lin_cols[0]} law" if lin_cols
                  else f"poles of the N4SID model, {cols[0]}" if cols else "")

    def mark(pz):
        out = Mode.from_dict(pz).flags()
        return f' <span class="flag">{out}</span>' if out else ""

    by_mode = mode_rows([Mode.from_dict(m) for m in ref], [[Mode.from_dict(p) for p in g] for g in groups])
    for n, (on_mode, cells) in enumerate(by_mode):
        tds = []
        for g, j in zip(groups, cells):
            if j is None:
                tds.append("<td>–</td><td>–</td>")
            else:
                pz = g[j]
                tds.append(f"<td>{pz['frequency_hz']:.3f}</td><td>{pz['damping_ratio']:.3f}{mark(pz)}</td>")
        label = f"mode {n + 1}" if on_mode else "(no mode)"
        pole_rows.append(f"<tr><td class='l'>{label}</td>{''.join(tds)}</tr>")
    sub = validation.get("subspace", {})
    pole_head = "".join(f"<th colspan=2>N4SID, {k} (order {sub.get(k, {}).get('order', '?')})</th>" for k in cols) \
        + "".join(f"<th colspan=2>linearised, {k} law</th>" for k in lin_cols)
    pole_sub = "".join("<th>f, Hz</th><th>ζ</th>" for _ in cols + lin_cols)
    first = sub.get(cols[0], {}) if cols else {}
    sv = ", ".join(f"{x:.3g}" for x in first.get("singular_values", [])[:6])
    subspace_note = (
        f"<p>{html.escape(validation.get('inputs_note', ''))}. Record decimated by "
        f"{first.get('decimation', 1)} to {first.get('sample_rate_hz', float('nan')):g} Hz; model order "
        f"chosen from the largest gap of the Hankel singular values (first: {sv}); "
        f"<span class='flag'>*</span> = pole not found within 1 % and 0.05 in the models of the next two "
        f"orders, <span class='flag'>!</span> = unstable. Rows: the {row_source}; each column's poles or modes "
        f"are paired with them (least total |s<sub>row</sub> − s| / |s<sub>row</sub>|, each within "
        f"{100 * MODE_ROW_TOLERANCE:g} %), the others are listed below as (no mode): a mode the record does not excite "
        f"is not identified.</p>") if cols else ""
    if validation["diverged"]:
        status = f'<p class="bad">The re-simulation with the identified law diverged: ' \
                 f'{html.escape(validation["reason"])}. No fit or identified poles are reported.</p>'
    else:
        status = f"<p>Re-simulation fit of the collective rotation: <b>{validation['fit_percent']:.3f} %</b></p>"
    body = f"""<h1>Validation of an identified arm law</h1>
<p>Experiment <code>{html.escape(experiment_name)}</code>; law <b>{result['law']}</b>,
method {result['method']}, motion {result['motion']}; regressor condition number
{result['condition_number']:.2e}; residual RMS {result['residual_rms']:.2e} W.</p>
{status}
<h2>Identified parameters</h2>
<table><tr><th class="l">joint</th><th class="l">parameter</th><th class="l">unit</th><th>imposed</th>
<th>identified</th><th>std. error</th><th>error, %</th><th class="l">flags</th></tr>
{''.join(rows)}</table>
{dissipation}
<h2>Poles of subspace models (seat acceleration to collective rotation) and modes of the linearised mechanism</h2>
{subspace_note}
<table><tr><th></th>{pole_head}</tr><tr><th></th>{pole_sub}</tr>{''.join(pole_rows)}</table>
"""
    write_page(path, f"pilotdyn validation: {experiment_name}", body, figures)


def write_comparison_report(path, comparison: dict, figures: list[tuple[Path, str]]) -> None:
    """Write the law comparison's ``report.html`` atomically (``pilotdyn compare-laws``).

    Parameters
    ----------
    path : str or Path
    comparison : dict
        The ``comparison.json`` content (:meth:`LawComparison.to_dict`).
    figures : list of (Path, str)
        PNG files and their captions, inlined as data URIs.
    """
    rows = []
    for c in comparison["candidates"]:
        ident = c["identifiability"]
        cond = ident["condition_number"]
        coll = c["cv_collective_fit_percent"]
        mark = " ★" if c["law"] == comparison["winner"] else ""
        reasons = "; ".join(c["reasons"]) or ("every parameter determined" if not ident["undeterminable"] else "")
        if ident["undeterminable"]:
            reasons += ("; " if reasons else "") + "undeterminable: " + ", ".join(ident["undeterminable"])
        corr = max(c["motion_correlation"].items(), key=lambda kv: kv[1])
        rows.append(
            f'<tr><td class="l">{html.escape(c["law"])}{mark}</td><td>{c["n_parameters"]}</td>'
            f'<td class="l {"" if c["fits"] else "bad"}">{"yes" if c["fits"] else "no"}</td>'
            f'<td>{_fmt(c["cv_power_relative"], 3)}</td><td>{_fmt(100 * c["lack_of_fit"], 3)}</td>'
            f'<td>{_fmt(coll, 5)}</td><td>{c["bic"]:.1f}</td><td>{c["aic"]:.1f}</td>'
            f'<td>{_fmt(cond, 2)}</td><td>{_fmt(c["ljung_box"]["p_value"], 2)}</td>'
            f'<td class="l">{html.escape(corr[0])} {corr[1]:.2f}</td>'
            f'<td class="l">{html.escape(reasons)}</td></tr>')
    verdict = (f'<p>Winner: <b>{html.escape(comparison["winner"])}</b> ({comparison["confidence"]} evidence).</p>'
               if comparison["winner"] else '<p class="bad"><b>No candidate fits.</b></p>')
    records = ", ".join(f"<code>{html.escape(r)}</code>" for r in comparison["records"])
    body = f"""<h1>Which law? Comparison of candidate joint laws</h1>
<p>Records {records}; {comparison["n_samples"]} samples ({comparison["n_effective"]:.0f} effectively
independent), {comparison["folds"]} blocks per record for the cross-validation. Reference model:
a generic per-coordinate law in {", ".join(html.escape(t) for t in comparison["reference"]["terms"])};
its held-out power error is {comparison["reference"]["cv_power_relative"]:.3g} of RMS Π_j.</p>
{verdict}
<p>{html.escape(comparison["summary"])}</p>
<h2>Candidates</h2>
<table><tr><th class="l">law</th><th>n_p</th><th class="l">fits</th><th>held-out power error</th>
<th>residual predicted, %</th><th>held-out collective fit, %</th><th>BIC</th><th>AIC</th>
<th>condition number</th><th>Ljung-Box p</th><th class="l">largest motion correlation</th>
<th class="l">why (not)</th></tr>
{''.join(rows)}</table>
<p>A candidate <i>fits</i> when the reference model predicts at most
{100 * comparison["criteria"]["lack_of_fit"]:.0f} % of its held-out power residual, its re-simulation
holds and no stiffness or damping is significantly negative; among those whose every parameter is
determined (standard error below {100 * comparison["criteria"]["undetermined_relative_stderr"]:.0f} % of
the value) the lowest BIC wins (docs/laws.md).</p>
"""
    write_page(path, "pilotdyn law comparison", body, figures)


def write_page(path, title: str, body: str, figures: list[tuple[Path, str]]) -> None:
    """Write one self-contained HTML page atomically: the reports' one page writer.

    Parameters
    ----------
    path : str or Path
        The ``.html`` file (:func:`pilotdyn.io.files.atomic_path`).
    title : str
        The page's title (plain text; escaped here).
    body : str
        HTML of the page's content, headings included.
    figures : list of (Path, str)
        PNG files and their captions, inlined as data URIs under a heading "Figures"; the
        page sets ``data-figures-loaded`` on its body to the number of figures the browser
        decoded (a check that the report shows them).
    """
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>{_STYLE}</style></head>
<body>
{body.rstrip()}
<h2>Figures</h2>
{''.join(_img(p, c) for p, c in figures)}
<script>
window.addEventListener('load', function () {{
  var imgs = Array.prototype.slice.call(document.images);
  document.body.setAttribute('data-figures-loaded',
    String(imgs.filter(function (i) {{ return i.complete && i.naturalWidth > 0; }}).length));
}});
</script>
</body></html>
"""
    with atomic_path(path) as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
