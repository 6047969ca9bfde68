"""Figures (matplotlib, Agg backend), written atomically as PNG."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..io.files import atomic_path  # noqa: E402

__all__ = ["plot_sensor_positions", "plot_noise_study", "save_figure", "plot_law_comparison", "bode_phases",
           "plot_bode", "plot_impedance_requirements"]


def save_figure(fig, path) -> None:
    """Save a figure as PNG atomically and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        Closed once saved.
    path : str or os.PathLike
        The PNG file (120 dpi); its folder must exist. Replaced only once fully written
        (:func:`pilotdyn.io.files.atomic_path`).
    """
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=120)
    finally:
        plt.close(fig)


def plot_sensor_positions(exact, measured, path) -> None:
    """Exact against measured IMU positions, X and Y as the paper's Figs. 10 and 12, and Z.

    Parameters
    ----------
    exact, measured : Experiment
        The same run without and with measurement noise.
    path : str or Path
        PNG file.
    """
    names = list(exact.imus)
    fig, axes = plt.subplots(len(names), 3, figsize=(14, 3.2 * len(names)), sharex=True, squeeze=False)
    t = exact.time
    for row, name in enumerate(names):
        for col, (axis, label) in enumerate(((0, "X"), (1, "Y"), (2, "Z"))):
            ax = axes[row, col]
            ax.ticklabel_format(axis="y", useOffset=False)
            ax.plot(t, 1e3 * exact.imus[name].position[:, axis], lw=1.0, label="exact")
            ax.plot(t, 1e3 * measured.imus[name].position[:, axis], lw=0.8, alpha=0.8, label="measured")
            ax.set_ylabel(f"{name} {label}, mm")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time, s")
    axes[0, 0].legend(loc="upper right")
    eps = measured.noise.get("epsilon", 0.0)
    fig.suptitle(f"IMU positions, world frame: exact and measured (noise epsilon = {eps:g})")
    fig.tight_layout()
    save_figure(fig, path)


def plot_collective(validation, path) -> None:
    """Measured and re-simulated collective rotation (as the paper's Figs. 8, 9, 11)."""
    v = validation
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=False)
    t = v.time
    for ax, window in zip(axes, (None, (t[0] + 0.5 * (t[-1] - t[0]), t[0] + 0.5 * (t[-1] - t[0]) + 3.0))):
        ax.plot(t, 1e3 * v.measured, lw=1.2, label="measured")
        if v.resimulated is not None:
            ax.plot(t, 1e3 * v.resimulated, lw=0.9, ls="--", label="re-simulated, identified law")
        ax.set_ylabel("collective rotation, mrad")
        ax.grid(alpha=0.3)
        if window is not None:
            ax.set_xlim(*window)
    axes[-1].set_xlabel("time, s")
    axes[0].legend(loc="upper right")
    title = (f"fit {v.fit_percent:.3f} %" if v.fit_percent is not None
             else f"re-simulation diverged: {v.reason}")
    fig.suptitle(f"Collective rotation: {title}")
    fig.tight_layout()
    save_figure(fig, path)


def bode_phases(frf_data, frf_model=None, coherent=None):
    """Unwrapped phases (degrees) of a measured and a model frequency response, on one branch.

    The model's phase is unwrapped along frequency (it is smooth); the data's is the
    model's plus the wrapped phase of ``frf_data / frf_model``, so the two never differ by
    whole turns. Without a model the data's phase is unwrapped over the coherent points
    only (incoherent points are NaN), so noise between them cannot add turns.

    Parameters
    ----------
    frf_data : ndarray of shape (n_f,), complex
        Measured response (any unit), increasing frequency.
    frf_model : ndarray of shape (n_f,), complex, optional
        Model response at the same frequencies.
    coherent : ndarray of shape (n_f,), bool, optional
        Points of ``frf_data`` to trust (default all).

    Returns
    -------
    (ndarray, ndarray or None)
        Data phase and model phase, degrees, shape (n_f,).
    """
    import numpy as np

    data = np.asarray(frf_data)
    good = np.ones(data.shape, bool) if coherent is None else np.asarray(coherent, bool)
    if frf_model is not None:
        model = np.asarray(frf_model)
        ph_model = np.degrees(np.unwrap(np.angle(model)))
        ph_data = ph_model + np.degrees(np.angle(data / model))
        return ph_data, ph_model
    ph_data = np.full(data.shape, np.nan)
    if good.any():
        ph_data[good] = np.degrees(np.unwrap(np.angle(data[good])))
    return ph_data, None


def plot_bode(validation, path, min_coherence: float = 0.8, f_max: float = 30.0) -> None:
    """Feedthrough frequency response per excited seat axis: data (H1) against the model.

    One column per excited axis (seat acceleration x, y, z to collective rotation):
    magnitude and phase of the data (Welch H1, multiple-input H1 with several axes, where
    the coherence reaches ``min_coherence``) and of the identified law's linearised
    mechanism; the (multiple) coherence below. Phases from :func:`bode_phases`.

    Parameters
    ----------
    validation : pilotdyn.validation.resimulation.Validation
    path : str or Path
        PNG file.
    min_coherence : float
        Data points below this coherence are not drawn.
    f_max : float
        Hz, upper end of the frequency axis.
    """
    import numpy as np

    v = validation
    f = v.frequency_hz
    band = (f > 0) & (f <= f_max)
    good = band & (v.coherence >= min_coherence)
    n = len(v.axes)
    fig, axes = plt.subplots(3, n, figsize=(5.5 * n + 2.5, 8), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2, 1]})
    for j, axis in enumerate(v.axes):
        ax1, ax2, ax3 = axes[:, j]
        data = v.frf_data[band, j]
        model = None if v.frf_model is None else v.frf_model[band, j]
        ph_data, ph_model = bode_phases(data, model, good[band])
        ax1.loglog(f[good], np.abs(v.frf_data[good, j]), ".", color="C0", ms=4,
                   label=f"data ({'multiple-input ' if n > 1 else ''}H1, coherence ≥ {min_coherence})")
        if model is not None:
            ax1.loglog(f[band], np.abs(model), color="C1", lw=1.2, label="identified law (linearised)")
            ax2.semilogx(f[band], ph_model, color="C1", lw=1.2)
        ax2.semilogx(f[good], ph_data[good[band]], ".", color="C0", ms=4)
        ax3.semilogx(f[band], v.coherence[band], lw=1.0)
        ax1.set_title(f"seat acceleration {axis} to collective rotation")
        ax1.set_ylabel(f"|θ_c / a_{axis}|, rad/(m/s²)")
        ax2.set_ylabel("phase, deg")
        ax3.set_ylabel("multiple coherence" if n > 1 else "coherence")
        ax3.set_xlabel("frequency, Hz")
        ax3.set_ylim(0, 1.05)
        for ax in (ax1, ax2, ax3):
            ax.grid(alpha=0.3, which="both")
        ax1.legend(fontsize=8)
    fig.suptitle("Biodynamic feedthrough: seat acceleration " + ", ".join(v.axes)
                 + " to collective rotation")
    fig.tight_layout()
    save_figure(fig, path)


def plot_noise_study(result, path) -> None:
    """Error of each stiffness and damping over the noise seeds, per route (Tables 14, 16).

    One panel per ``k`` and ``r``: every seed's error % as a dot, the mean as a bar, for
    each route (ID, ID+KIN and, if run, ID+KIN+RI), with the level's bound as dashed lines;
    symmetric-log vertical axis, linear within ±10 %.

    Parameters
    ----------
    result : pilotdyn.studies.noise_study.NoiseStudyResult
    path : str or Path
        PNG file.
    """
    import numpy as np

    from ..studies.noise_study import BOUNDS

    routes = result.routes
    rows = [(i, r) for i, r in enumerate(result.rows) if r["name"] != "m0"]
    ncol = 3 if len(rows) > 4 else 2
    nrow = int(np.ceil(len(rows) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
    bound = BOUNDS.get(result.level)
    gen = np.random.default_rng(0)  # horizontal jitter of the dots only
    for ax, (i, row) in zip(axes.flat, rows):
        for j, route in enumerate(routes):
            errs = np.array([s[route]["parameters"][i]["error_percent"] for s in result.per_seed], dtype=float)
            x = j + gen.uniform(-0.15, 0.15, errs.size)
            ax.plot(x, errs, "o", ms=3, alpha=0.6, color=f"C{j}")
            ax.plot([j - 0.3, j + 0.3], [errs.mean()] * 2, color="k", lw=2)
        if bound is not None:
            for b in (-bound, bound):
                ax.axhline(b, color="0.4", ls="--", lw=0.8)
        ax.axhline(0.0, color="0.7", lw=0.6)
        ax.set_yscale("symlog", linthresh=10.0)
        ax.set_xticks(range(len(routes)), routes)
        coord = "" if row["coordinate"] == "all" else f"_{row['coordinate']}"
        ax.set_title(f"{row['joint']} {row['name']}{coord}")
        ax.set_ylabel("error, %")
        ax.grid(alpha=0.3, axis="y")
    for ax in list(axes.flat)[len(rows):]:
        ax.set_visible(False)
    fig.suptitle(f"{result.title}\n{len(result.seeds)} seeds: dots = seeds, bars = means"
                 + (f", dashed = ±{bound:g} % bound" if bound is not None else ""), fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)


def plot_law_comparison(comparison, path) -> None:
    """Figure of a law comparison (:func:`pilotdyn.validation.law_selection.compare_laws`).

    Four panels, one bar per candidate (green: fits, red: does not; hatched: a parameter
    undeterminable; the winner outlined):
    held-out power error (relative to RMS ``Pi_j``, log scale, the reference model's as a
    line), the fraction of the held-out residual the reference model predicts (the lack-of-fit
    limit as a line), BIC above the lowest, and the held-out collective-rotation fit (%).

    Parameters
    ----------
    comparison : LawComparison
    path : str or os.PathLike
        PNG file to write.
    """
    import numpy as np

    from ..validation.law_selection import LACK_OF_FIT

    cands = list(comparison.candidates)
    names = [c.kind for c in cands]
    x = np.arange(len(cands))
    colours = ["tab:green" if c.fits else "tab:red" for c in cands]
    edges = ["k" if c.kind == comparison.winner else "none" for c in cands]
    hatches = ["//" if c.undeterminable else "" for c in cands]  # cannot win: a parameter undetermined
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    ax = axes[0, 0]
    ax.bar(x, [max(c.cv_power, 1e-16) for c in cands], color=colours, edgecolor=edges, linewidth=2,
           hatch=hatches)
    ax.axhline(comparison.reference_cv_power, color="0.4", ls="--", label="reference model")
    ax.set_yscale("log")
    ax.set_ylabel("held-out power error / RMS Π_j")
    ax.legend(loc="upper left")
    ax = axes[0, 1]
    ax.bar(x, [100 * c.lack_of_fit for c in cands], color=colours, edgecolor=edges, linewidth=2,
           hatch=hatches)
    ax.axhline(100 * LACK_OF_FIT, color="0.4", ls="--", label="limit")
    ax.set_ylabel("held-out residual predicted by the reference, %")
    ax.set_ylim(min(-10.0, 100 * min(c.lack_of_fit for c in cands) - 5), 105)
    ax.legend(loc="upper left")
    ax = axes[1, 0]
    bic0 = min(c.bic for c in cands)
    ax.bar(x, [c.bic - bic0 + 1.0 for c in cands], color=colours, edgecolor=edges, linewidth=2,
           hatch=hatches)
    ax.set_yscale("log")
    ax.set_ylabel("BIC − lowest BIC + 1")
    ax = axes[1, 1]
    fits = [c.cv_collective_fit if c.cv_collective_fit is not None else np.nan for c in cands]
    ax.bar(x, fits, color=colours, edgecolor=edges, linewidth=2,
           hatch=hatches)
    ax.set_ylabel("held-out collective-rotation fit, %")
    finite = [f for f in fits if np.isfinite(f)]
    if finite:
        ax.set_ylim(min(finite) - 0.05 * (100 - min(finite)) - 0.1, 100.0)
    else:
        ax.text(0.5, 0.5, "not re-simulated", transform=ax.transAxes, ha="center")
    for ax in axes.flat:
        ax.set_xticks(x)
        ax.set_xticklabels(names, rotation=35, ha="right", fontsize=8)
        ax.grid(alpha=0.3, axis="y")
    verdict = (f"winner {comparison.winner} ({comparison.confidence} evidence)" if comparison.winner
               else "no candidate fits")
    fig.suptitle(f"Law comparison: {verdict}; green fits, red does not, hatched: undeterminable parameters")
    fig.tight_layout()
    save_figure(fig, path)


def plot_impedance_requirements(requirements, path) -> None:
    """Each impedance entry's error per collective sensor and seat amplitude (``pilotdyn design``).

    Parameters
    ----------
    requirements : ImpedanceRequirements
        :func:`pilotdyn.studies.impedance_requirements.impedance_requirements`'s result.
    path : str or Path
        PNG file: one panel per entry of ``ENTRIES``, the mean error over seeds (%) with its
        SD (one record's scatter) as the bar, per sensor (coarse to fine) and amplitude, the
        record's information limit (``bound_sd``, no unbiased estimator scatters less) as
        dashes at ± it; the target band shaded.
    """
    import numpy as np

    from ..studies.impedance_requirements import ENTRIES, sensor_label

    r = requirements
    labels = [sensor_label(*s).replace(", ", "\n") for s in r.sensors]
    x = np.arange(len(labels))
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    width = 0.8 / max(1, len(r.amplitudes))
    for j, (ax, entry) in enumerate(zip(axes.ravel(), ENTRIES)):
        ax.axhspan(-r.target, r.target, color="0.9", zorder=0)
        ax.axhline(0.0, color="k", lw=0.6)
        for a, amp in enumerate(r.amplitudes):
            off = (a - (len(r.amplitudes) - 1) / 2) * width
            line = ax.errorbar(x + off, r.mean[a, :, j], yerr=r.sd[a, :, j], fmt="o", capsize=3,
                               label=f"seat {amp * r.rms_acceleration:g} m/s² RMS")
            for sign in (1.0, -1.0):                                 # the record's information limit
                ax.plot(x + off, sign * r.bound_sd[a, :, j], ls="none", marker="_", ms=14, mew=2,
                        color=line[0].get_color(), alpha=0.6,
                        label="± information limit (1 SD)" if (sign > 0 and a == 0) else None)
        ax.set_title(entry)
        ax.set_xticks(x, labels, fontsize=8)
        ax.grid(alpha=0.3)
        if j % 3 == 0:
            ax.set_ylabel("error, % (mean ± SD over seeds)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"the arm's impedance against the collective sensor: {r.duration:g} s records, "
                 f"{r.errors.shape[2]} seeds, the rig's other imperfections; shaded: ±{r.target:g} %")
    fig.tight_layout()
    save_figure(fig, path)
