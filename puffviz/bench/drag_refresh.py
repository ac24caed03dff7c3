"""Bench section ``drag-refresh``: holding the drag factor fixed between refreshes, its error against its cost.

The engine's exact-exponential step holds f = 1 + 0.15 Re_p^0.687 fixed between drag evaluations;
``Params.drag_refresh_interval`` = h re-evaluates it at least every h. The reference is eq. 1 of the paper with f
evaluated continuously, integrated by ``scipy.integrate.solve_ivp`` on the identical piecewise-constant fluid
velocity sequence (read back from the engine's public snapshots), so that every difference is the error of holding
f fixed. The report's text explains the set-up in full.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..palette import species_color
from ..scenes import load_scene
from .framework import SNYDER_LUMLEY, Config, SectionResult, fmt_t, stats, table


def _homogeneous_turbulence(params, y_over_m: float) -> dict:
    """Variances and Eulerian eddy lifetime of the decaying law at ``y_over_m``: V²/<u_i'²> = A_i (y/M - xi0)^n,
    k = <u'²> + <v'²>/2, eps = -V dk/dy, T_I = C k/eps (engine/flow.py)."""
    V, M = params.mean_flow, params.grid_mesh
    s = y_over_m - params.decay_origin
    decay = s ** params.decay_exponent
    var_lat = V * V / (params.decay_lateral * decay)
    var_str = V * V / (params.decay_streamwise * decay)
    k = var_lat + 0.5 * var_str
    eps = -V * (-params.decay_exponent * k / (M * s))   # eps = -V dk/dy, k ∝ (y/M - xi0)^-n
    return {"var_lat": var_lat, "var_str": var_str, "k": k, "eps": eps, "T_I": params.eddy_time_constant * k / eps}


def _reference(times, x0, v0, uf_seq, d, rho_p, params, rtol):
    """Eq. 1 with f updated continuously, integrated by DOP853 between consecutive ``times``.

    ``uf_seq[m]`` (n, 3) is the fluid velocity seen on [times[m], times[m+1]) (the same piecewise-constant sequence
    the engine used). All n particles of one species are integrated together (one vector system); the step restarts
    at every time in ``times`` so that no step straddles a jump of u. Returns positions and velocities (len(times),
    n, 3) and the wall time.
    """
    from scipy.integrate import solve_ivp

    n = x0.shape[0]
    nu = params.fluid_kinematic_viscosity
    tau_st = rho_p * d * d / (18.0 * params.dynamic_viscosity)
    g_eff = params.gravity * (1.0 - params.fluid_density / rho_p)

    def rhs(t, y, uf):
        v = y[3 * n:].reshape(n, 3)
        slip = uf - v
        re = np.sqrt((slip * slip).sum(axis=1)) * d / nu
        f = 1.0 + 0.15 * re ** 0.687
        acc = slip * (f / tau_st)[:, None]
        acc[:, 1] -= g_eff
        return np.concatenate([y[3 * n:], acc.ravel()])

    X = np.empty((len(times), n, 3))
    U = np.empty((len(times), n, 3))
    X[0], U[0] = x0, v0
    y = np.concatenate([x0.ravel(), v0.ravel()])
    t0 = time.perf_counter()
    for m in range(len(times) - 1):
        sol = solve_ivp(rhs, (times[m], times[m + 1]), y, method="DOP853", rtol=rtol, atol=rtol * 1e-3,
                        args=(uf_seq[m],))
        if not sol.success:
            raise RuntimeError(f"reference integration failed on [{times[m]}, {times[m + 1]}]: {sol.message}")
        y = sol.y[:, -1]
        X[m + 1] = y[:3 * n].reshape(n, 3)
        U[m + 1] = y[3 * n:].reshape(n, 3)
    return X, U, time.perf_counter() - t0


def _engine_path(params, x0, v0, d, rho_p, times, seed):
    """Positions, velocities (len(times), n, 3) and fluid velocity seen (len(times), n, 3) of one engine run,
    observed at ``times`` (through the public advance/snapshot), plus the event counts."""
    from engine import Simulation

    n = x0.shape[0]
    sim = Simulation.from_arrays(params, x0, v0, np.full(n, d), np.full(n, rho_p), seed=seed)
    X = np.empty((len(times), n, 3))
    U = np.empty_like(X)
    UF = np.empty_like(X)
    for m, t in enumerate(times):
        snap = sim.advance(t).snapshot()
        X[m], U[m], UF[m] = snap.position, snap.velocity, snap.fluid_velocity_seen
    eddies = sim.counters["eddies"]
    # own events are eddy changes after t = 0 (each particle met its first eddy at t = 0) and drag refreshes
    refreshes = sim.counters["own_events"] - (eddies - n)
    return X, U, UF, eddies, refreshes


def _check_sequence(times, bounds, uf_held):
    """The sequence must be piecewise constant on the eddies: both halves of an eddy see the same u, and every
    eddy boundary changes it (a failure means the engine's eddy times are not the ones assumed here)."""
    eddy = np.searchsorted(np.asarray(bounds), times[:-1], side="right") - 1
    for m in range(1, len(uf_held)):
        same = np.array_equal(uf_held[m], uf_held[m - 1])
        if same != (eddy[m] == eddy[m - 1]):
            raise RuntimeError(f"drag-refresh bench: the fluid velocity seen on [{times[m]}, {times[m + 1]}) "
                               f"{'did not change' if same else 'changed'} unexpectedly: the engine's eddy change "
                               f"times differ from t_k = k T")


def _engine_time(params, n, d, rho_p, v_start, t_end, seed) -> float:
    """Wall time (s) of one engine run of ``n`` particles from build to ``t_end`` (no observation in between)."""
    from engine import Simulation

    x0 = np.zeros((n, 3))
    v0 = np.tile(v_start, (n, 1))
    t0 = time.perf_counter()
    Simulation.from_arrays(params, x0, v0, np.full(n, d), np.full(n, rho_p), seed=seed).advance(t_end)
    return time.perf_counter() - t0


def section_drag_refresh(cfg: Config) -> SectionResult:
    """Error of holding f fixed between refreshes against solve_ivp with f continuous, and the engine's cost."""
    import numba

    from engine import Params, terminal_velocity


    log = cfg.log
    n = 16 if cfg.quick else 256
    n_time = 64 if cfg.quick else 512
    time_repeats = 3 if cfg.quick else 5
    y_over_m = 20.0
    seed = 7
    base = Params(collisions=False)
    turb = _homogeneous_turbulence(base, y_over_m)
    lifetime = turb["T_I"]
    t_end = 0.1 if cfg.quick else load_scene("copper").end_time()
    fractions = [None, 1.0, 0.25, 1 / 16, 1 / 64] if cfg.quick else [None, 4.0, 1.0, 0.25, 1 / 16, 1 / 64]
    # eddies change at known times (a synchronised start), so that the reference can be given the same sequence
    params0 = base.replace(turbulence_model="homogeneous", eddy_crossing=False,
                           homogeneous_variance_lateral=turb["var_lat"],
                           homogeneous_variance_streamwise=turb["var_str"], homogeneous_eddy_lifetime=lifetime,
                           sample_interval=t_end, eddy_start="synchronised", drag_refresh="eddies-and-collisions")
    tolerances = [0.016, base.drag_tolerance] if cfg.quick else [0.064, 0.016, base.drag_tolerance, 0.001]
    # observation times: every eddy boundary (accumulated as the engine does, t_k = t_(k-1) + T) and each midpoint
    bounds = [0.0]
    while bounds[-1] + lifetime < t_end:
        bounds.append(bounds[-1] + lifetime)
    times = sorted({t for b in bounds for t in (b, b + 0.5 * lifetime) if t < t_end} | {t_end})
    times = np.array(times)

    species_rows, data_species = [], {}
    for name in SNYDER_LUMLEY:
        sp = load_scene(name).species[0]
        d, rho_p = sp.diameter, sp.density
        tau_st = rho_p * d * d / (18.0 * base.dynamic_viscosity)
        vt = float(terminal_velocity(base, d, rho_p))
        x0 = np.zeros((n, 3))
        x0[:, 1] = y_over_m * base.grid_mesh
        v_start = np.array([0.0, base.mean_flow - vt, 0.0])
        v0 = np.tile(v_start, (n, 1))
        # the fluid velocity sequence: from the paper's setting (None), read at the midpoints, where it is the
        # value held on the whole interval [t_m, t_(m+1)) (all particles change eddies at the same times)
        # the settings: the paper's (refresh at eddy changes only: None), fixed intervals h (fractions of tau_St),
        # and the error bound at several tolerances (keyed by the string "tol=...")
        settings = []
        for frac in fractions:
            h = None if frac is None else frac * tau_st
            settings.append((frac, h, params0.replace(drag_refresh_interval=h)))
        for tol in tolerances:
            settings.append((f"tol={tol:g}", None, params0.replace(drag_refresh="error-bound", drag_tolerance=tol)))
        runs = {}
        for frac, h, p in settings:
            runs[frac] = _engine_path(p, x0, v0, d, rho_p, times, seed)
        # The fluid velocity held on [t_m, t_(m+1)) is the one a snapshot at t_(m+1) reports: advance(t) processes
        # the events strictly before t, so an eddy change at t_(m+1) itself is not yet applied there.
        uf_seen = runs[None][2]
        uf_held = uf_seen[1:]
        _check_sequence(times, bounds, uf_held)
        same_u = all(np.array_equal(runs[f][2], uf_seen) for f, _, _ in settings)
        log(f"  drag-refresh: {name}: reference (solve_ivp DOP853, {len(times) - 1} intervals, {n} particles)")
        Xr, Ur, ref_s = _reference(times, x0, v0, uf_held, d, rho_p, base, 1e-12)
        Xc, Uc, _ = _reference(times, x0, v0, uf_held, d, rho_p, base, 1e-10)
        floor_x = float(np.abs(Xc - Xr).max())
        floor_v = float(np.abs(Uc - Ur).max())
        # engine cost: n_time particles from build to t_end, settings interleaved, median of repeats
        # (one numba thread: the cost of the work itself, not of waiting for a second thread on a shared machine)
        t_runs = {f: [] for f, _, _ in settings}
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            for _ in range(time_repeats):
                for frac, h, p in settings:
                    t_runs[frac].append(_engine_time(p, n_time, d, rho_p, v_start, t_end, seed))
        finally:
            numba.set_num_threads(threads)
        rows = []
        for frac, h, p in settings:
            X, U, _, eddies, refreshes = runs[frac]
            ex = np.sqrt(((X - Xr) ** 2).sum(axis=2))
            ex_lat = np.sqrt(((X - Xr)[..., [0, 2]] ** 2).sum(axis=2))
            ev = np.sqrt(((U - Ur) ** 2).sum(axis=2))
            bound = isinstance(frac, str)
            rows.append({
                "setting": frac if bound else ("None" if frac is None else _frac_label(frac)),
                "fraction": None if bound else frac, "error_bound": bound,
                "tolerance": p.drag_tolerance if bound else None,
                "interval_s": h, "effective_interval_s": lifetime if h is None else min(h, lifetime),
                "max_dx": float(ex.max()), "rms_dx": float(np.sqrt((ex ** 2).mean())),
                "max_dx_lateral": float(ex_lat.max()), "rms_dx_lateral": float(np.sqrt((ex_lat ** 2).mean())),
                "max_dv": float(ev.max()), "rms_dv": float(np.sqrt((ev ** 2).mean())),
                "refreshes_per_particle": refreshes / n, "eddies_per_particle": eddies / n,
                "time": stats(t_runs[frac]), "time_per_particle_s": float(np.median(t_runs[frac])) / n_time,
            })
        orders = _orders(rows)
        data_species[name] = {"diameter": d, "density": rho_p, "tau_stokes": tau_st, "terminal_velocity": vt,
                              "reference_s": ref_s, "reference_floor_dx": floor_x, "reference_floor_dv": floor_v,
                              "same_fluid_velocity": same_u, "rows": rows, "orders": orders}
        species_rows.append(name)

    fig = _plot_drag(cfg.out / "drag-refresh-work-precision.png", data_species, lifetime, n_time)
    md = _drag_markdown(cfg, data_species, turb, _homogeneous_turbulence(base, 171.0), y_over_m, lifetime, t_end,
                        n, n_time, time_repeats, len(times))
    data = {"particles": n, "timing_particles": n_time, "t_end": t_end, "y_over_m": y_over_m, "turbulence": turb,
            "eddy_lifetime": lifetime, "observations": len(times), "species": data_species}
    return SectionResult("drag-refresh", "Drag refresh: work against precision", md, [fig], data)


def _frac_label(frac: float) -> str:
    if frac >= 1:
        return f"{frac:g}τ" if frac != 1 else "τ"
    return f"τ/{1 / frac:g}"


def _orders(rows) -> list:
    """Observed order p between consecutive refresh settings (max errors): e ∝ h^p."""
    out = []
    fine = [r for r in rows if not r.get("error_bound") and r["interval_s"] is not None
            and r["interval_s"] < r["effective_interval_s"] * 1.0000001
            and r["interval_s"] < 0.5 * rows[0]["effective_interval_s"]]
    for a, b in zip(fine, fine[1:]):
        ratio = a["interval_s"] / b["interval_s"]
        out.append({"from": a["setting"], "to": b["setting"],
                    "p_dx": math.log(a["max_dx"] / b["max_dx"]) / math.log(ratio) if b["max_dx"] > 0 else math.nan,
                    "p_dv": math.log(a["max_dv"] / b["max_dv"]) / math.log(ratio) if b["max_dv"] > 0 else math.nan})
    return out


def _drag_markdown(cfg, sp, turb, turb171, y_over_m, lifetime, t_end, n, n_time, time_repeats, n_obs) -> str:
    md = []
    md.append(
        "The engine's exact-exponential step holds the drag factor f = 1 + 0.15 Re_p^0.687 fixed between drag "
        "evaluations. The default, `Params.drag_refresh = \"error-bound\"`, re-evaluates it whenever f at the "
        "particle's slip has drifted by `drag_tolerance` (0.004) from the f in use (a time found in closed form along "
        "the trajectory); the rows 'error bound' show it at several tolerances. The other rows use the paper's rule, "
        "f only at eddy changes (`drag_refresh = \"eddies-and-collisions\"`, row None), with "
        "`Params.drag_refresh_interval` = h re-evaluating it at least every h besides. The reference is eq. 1 with f evaluated continuously, integrated by "
        "`scipy.integrate.solve_ivp` (DOP853, rtol = 1e-12, atol = 1e-15), restarted at every jump of the fluid "
        "velocity. τ below is each species' Stokes time ρ_p d²/(18 μ).\n\n"
        "**Same fluid-velocity sequence for both.** The comparison uses `turbulence_model = \"homogeneous\"` with "
        "`eddy_crossing = False`: every eddy lasts exactly T, so all particles change eddies at the same times "
        "t_k = t_(k-1) + T (accumulated in floating point as the engine does), whatever their velocity, and the "
        "fluctuation drawn for eddy k of particle i is a pure function of (seed, i, k) (counter-based random streams), "
        "independent of the drag refresh. The sequence u_i(t) is read back from the engine's public snapshots "
        "(`fluid_velocity_seen` at each observation time, which is the value held just before it) of the "
        "refresh-None run and handed to the reference, "
        "which integrates each eddy interval with that constant u. The runs with refresh also expose their "
        "sequences, and the report checks they are bit-identical to it. Eddy end times therefore never diverge "
        "between engine and reference, so every difference below is the error of holding f fixed (plus the "
        "reference's own error, bounded in the last column).\n\n"
        f"The homogeneous turbulence has the decaying law's values at y/M = {y_over_m:g} (the release, where it is "
        f"strongest): lateral variance {turb['var_lat']:.4g} m²/s² (u' = {math.sqrt(turb['var_lat']):.4g} m/s), "
        f"streamwise {turb['var_str']:.4g} m²/s², eddy lifetime T = T_I = 0.3 k/ε = {lifetime * 1e3:.3f} ms "
        f"and no crossing-time limit. (In the scenes T_I grows downstream in proportion to y/M − ξ0, to "
        f"{turb171['T_I'] * 1e3:.0f} ms at y/M = 171, and the crossing limit shortens the heavy particles' eddies; "
        f"the error of refresh None grows with the eddy lifetime, see the order check.) {n} particles per species "
        f"(the same seed), started at the "
        f"mean flow minus the terminal velocity, t = 0 → {t_end:.4g} s; errors are over all particles at "
        f"{n_obs} observation times (every eddy boundary and mid-eddy). Cost: wall time of an engine run with "
        f"{n_time} particles from build to t_end (no observation in between) on one numba thread, median "
        f"(min..max) of {time_repeats} interleaved repeats, per particle; and refresh events per particle.")
    if cfg.quick:
        md.append("\n**--quick: few particles and a short run, for the test suite.**")
    for name, s in sp.items():
        md.append(f"\n**{name}** (d = {s['diameter'] * 1e6:g} µm, ρ_p = {s['density']:g} kg/m³, "
                  f"τ = {s['tau_stokes'] * 1e3:.4g} ms, terminal velocity {s['terminal_velocity'] * 100:.4g} cm/s, "
                  f"T/τ = {lifetime / s['tau_stokes']:.3g}; fluid velocity sequence identical in all runs: "
                  f"{'yes' if s['same_fluid_velocity'] else '**NO**'}; reference {s['reference_s']:.2f} s, its "
                  f"error bound (rtol 1e-10 vs 1e-12): |Δx| {s['reference_floor_dx']:.2g} m, "
                  f"|Δv| {s['reference_floor_dv']:.2g} m/s)\n")
        rows = []
        for r in s["rows"]:
            if r.get("error_bound"):
                h = f"error bound, drag_tolerance = {r['tolerance']:g}" + (" (default)" if r["tolerance"] == 0.004
                                                                            else "")
            else:
                h = ("None (eddy changes only, the paper's)" if r["interval_s"] is None
                     else f"{r['setting']} = {r['interval_s'] * 1e3:.4g} ms")
            rows.append([h, f"{r['max_dx'] * 1e6:.3g}", f"{r['rms_dx'] * 1e6:.3g}",
                         f"{r['max_dx_lateral'] * 1e6:.3g}", f"{r['rms_dx_lateral'] * 1e6:.3g}",
                         f"{r['max_dv'] * 1e3:.3g}",
                         f"{r['rms_dv'] * 1e3:.3g}", f"{r['max_dv'] / s['terminal_velocity']:.2e}",
                         f"{r['refreshes_per_particle']:.4g}", f"{r['time_per_particle_s'] * 1e6:.3g}",
                         fmt_t(r["time"], 1e-3)])
        md.append(table(["refresh h", "max |Δx| µm", "RMS |Δx| µm", "max lateral |Δx| µm", "RMS lateral |Δx| µm",
                          "max |Δv| mm/s", "RMS |Δv| mm/s",
                          "max |Δv| / v_t", "refreshes / particle", "µs / particle",
                          f"run ms ({n_time} p., 1 thread)"], rows))
        fin = [r for r in s["rows"] if not r.get("error_bound")][-1]
        e_fin = fin["max_dv"] / s["terminal_velocity"]
        if fin["interval_s"] is not None and e_fin < 0.01 and s["orders"]:
            h1 = fin["interval_s"] * 0.01 / e_fin   # first order: e ∝ h
            md.append(f"\nFirst-order estimate of the refresh interval that keeps max |Δv| at 1 % of the terminal "
                      f"velocity: h ≈ {h1 * 1e3:.3g} ms = τ/{s['tau_stokes'] / h1:.3g}.")
        if s["orders"]:
            md.append("\nObserved order (max errors, e ∝ h^p): " + "; ".join(
                f"{o['from']} → {o['to']}: p(x) = {o['p_dx']:.2f}, p(v) = {o['p_dv']:.2f}" for o in s["orders"]))
    return "\n".join(md)


def _plot_drag(path: Path, sp, lifetime, n_time) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    (ax_xt, ax_vt), (ax_ve, ax_o) = axes
    for k, (name, s) in enumerate(sp.items()):
        rows = s["rows"]
        intervals = [r for r in rows if not r.get("error_bound")]
        c = species_color(name.replace("-", " "), k)
        t_med = np.array([r["time"]["median"] for r in rows]) / n_time * 1e6
        t_lo = np.array([r["time"]["min"] for r in rows]) / n_time * 1e6
        t_hi = np.array([r["time"]["max"] for r in rows]) / n_time * 1e6
        work = np.array([r["eddies_per_particle"] + r["refreshes_per_particle"] for r in rows])
        dx = np.array([r["max_dx"] for r in rows]) * 1e6
        dv = np.array([r["max_dv"] for r in rows]) * 1e3
        hrel = np.array([r["effective_interval_s"] / s["tau_stokes"] for r in intervals])
        dv_int = np.array([r["max_dv"] for r in intervals]) * 1e3
        for ax, xs, e in ((ax_xt, t_med, dx), (ax_vt, t_med, dv), (ax_ve, work, dv)):
            ax.loglog(xs, e, "o-", color=c, label=name)
            ax.loglog(xs[:1], e[:1], "s", color=c, ms=10, mfc="none")
            for r, xc, ye in zip(rows, xs, e):
                ax.annotate(r["setting"], (xc, ye), textcoords="offset points", xytext=(5, 3), fontsize=7, color=c)
        for ax, e in ((ax_xt, dx), (ax_vt, dv)):
            ax.errorbar(t_med, e, xerr=[t_med - t_lo, t_hi - t_med], fmt="none", ecolor=c, alpha=0.5, capsize=2)
        ax_o.loglog(hrel, dv_int / 1e3 / s["terminal_velocity"], "o-", color=c, label=name)
        ax_o.loglog(hrel[:1], dv_int[:1] / 1e3 / s["terminal_velocity"], "s", color=c, ms=10, mfc="none")
    # first-order guide through the finest point of the species with the largest error there
    last = {k: [r for r in sp[k]["rows"] if not r.get("error_bound")][-1] for k in sp}
    name = max(sp, key=lambda k: last[k]["max_dv"] / sp[k]["terminal_velocity"])
    r = last[name]
    h0 = r["effective_interval_s"] / sp[name]["tau_stokes"]
    e0 = 2.0 * r["max_dv"] / sp[name]["terminal_velocity"]
    hs = np.array([h0, h0 * 64])
    ax_o.loglog(hs, e0 * hs / h0, "k--", lw=1, label="slope 1 (first order)")
    ax_xt.set_ylabel("max |x − x_ref| (µm)")
    ax_vt.set_ylabel("max |u_p − u_p,ref| (mm/s)")
    ax_ve.set_ylabel("max |u_p − u_p,ref| (mm/s)")
    for ax in (ax_xt, ax_vt):
        ax.set_xlabel(f"cost: engine wall time per particle (µs; {n_time} particles, 1 thread; bars min..max)",
                      fontsize=9)
    ax_ve.set_xlabel("work: drag evaluations per particle (eddy changes + refreshes)")
    ax_o.set_xlabel("interval over which f is held fixed, min(h, T) / τ")
    ax_o.set_ylabel("max |u_p − u_p,ref| / terminal velocity")
    ax_xt.set_title("position error against wall time", fontsize=10)
    ax_vt.set_title("velocity error against wall time", fontsize=10)
    ax_ve.set_title("velocity error against drag evaluations", fontsize=10)
    ax_o.set_title("order check", fontsize=10)
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Drag refresh work–precision against solve_ivp with f continuous (eddy lifetime T = "
                 f"{lifetime * 1e3:.2f} ms; open squares: refresh None)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name
