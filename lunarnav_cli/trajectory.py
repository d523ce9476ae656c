"""``lunarnav trajectory``: fly a scenario's nominal trajectory, write it and plot it; import
a reference trajectory from another tool, or export one in the import format.

``lunarnav trajectory --scenario S`` writes ``nominal.csv``
(:meth:`trajectory.nominal.NominalTrajectory.to_csv`) and ``altitude_range.png``
(altitude vs range to the site, the paper's Fig. 2 style) to ``--out`` (default
``out/trajectory-<name>``); ``--export FILE`` also writes the nominal in the import format
(:func:`trajectory.importer.export_trajectory`); ``--json`` prints the summary of
:func:`summary` as JSON, otherwise a short human-readable summary.

``lunarnav trajectory import FILE --scenario BASE --out DIR`` checks and imports a trajectory
file (:func:`trajectory.importer.import_trajectory`) and writes ``DIR/nominal.csv``,
``DIR/scenario.toml`` (BASE flying it), ``DIR/import.json`` (what was checked and derived)
and ``DIR/altitude_range.png``; every analysis then runs on it with ``--nominal DIR`` or
``--scenario DIR/scenario.toml`` (docs/own_lander.md).
"""

# Imports inside functions: the command line loads only what the command it runs needs,
# so that `lunarnav --help` and a bad option answer at once.

import math
import os

from lunarnav.errors import InputError
from lunarnav_cli._common import (add_command, add_figure_format_arg, add_scenario_args,
                                  figure_file, load_from_args, parse_sets, print_json)

#: Events reported by ``--json`` (s from deorbit start).
JSON_EVENTS = ("deorbit", "pdi", "braking_end", "vertical_descent", "landing")


def add_parser(subparsers):
    p = add_command(
        subparsers, "trajectory", "fly, import or export the nominal (reference) trajectory",
        "Fly the scenario's nominal deorbit, coast and powered descent with point-mass + J2 "
        "gravity and Moon rotation; write nominal.csv and altitude_range.png. With the action "
        "'import FILE', check and import a trajectory from another tool instead "
        "(docs/own_lander.md).",
        ["lunarnav trajectory --scenario high --json",
         "lunarnav trajectory --scenario low --set trajectory.pdi_range_km=300",
         "lunarnav trajectory --scenario high --export out/high-export.csv",
         "lunarnav trajectory import lander.csv --scenario high --out out/my-lander "
         "--events braking_end=3608.3"])
    p.add_argument("action", nargs="?", choices=["import"],
                   help="'import': import the trajectory FILE (default: fly the scenario's)")
    p.add_argument("file", nargs="?", metavar="FILE",
                   help="trajectory to import: CSV or Parquet in the import format")
    add_scenario_args(p, "out/trajectory-<name>")
    p.add_argument("--export", default=None, metavar="FILE",
                   help="also write the nominal in the import format (CSV, or Parquet for "
                        ".parquet) with its events and site in FILE.events.toml")
    add_figure_format_arg(p)
    imp = p.add_argument_group("import options")
    imp.add_argument("--events", default=None, metavar="NAME=T,...",
                     help="event times (s, the file's time): deorbit, deorbit_end, pdi, "
                          "braking_end, vertical_descent, landing; missing ones come from "
                          "FILE.events.toml or are derived where a rule exists")
    imp.add_argument("--site-lat", dest="site_lat", default=None, metavar="DEG",
                     help="landing-site latitude, Moon-fixed (default: below the last sample)")
    imp.add_argument("--site-lon", dest="site_lon", default=None, metavar="DEG",
                     help="landing-site longitude, Moon-fixed, at t = 0 of the file")
    imp.add_argument("--thrust", default="hold", choices=["hold", "linear", "force"],
                     help="thrust between rows: the row's thrust acceleration held (default), "
                          "linear to the next row's, or the row's thrust force held (the "
                          "acceleration rising as the mass falls)")
    imp.add_argument("--tolerance", default=None, metavar="MPS2",
                     help="dynamical-consistency tolerance: the unmodelled acceleration "
                          "(m/s^2) the residual between rows may imply (default 1e-3)")
    imp.add_argument("--refly", action="store_true",
                     help="when the powered flight fails the consistency check, fly it "
                          "through the project's dynamics with the control law where the "
                          "engine is on (coasts stay coasts) and use that flight; refused "
                          "past a correction of 1 %% of full thrust RMS or 10 %% at any time")
    p.set_defaults(func=run)
    return p


def summary(nominal, name):
    """JSON-ready summary of a nominal: events, PDI, gates, throttle, TRN regions (SI)."""
    import numpy as np

    ev = nominal.events
    alt = nominal.altitude()
    rng = nominal.range_to_site()

    def at(t):
        k = nominal.index(t + 1e-9)
        return k

    k_pdi = at(ev["pdi"])
    k_vd = at(ev["vertical_descent"])
    k_land = at(ev["landing"])
    v_rel = nominal.velocity_relative()
    burning = nominal.throttle > 0.0
    regions = {}
    for reg in ("I", "II", "III", "IV", "V"):
        t0, t1 = nominal.trn_regions[reg]
        k0, k1 = at(t0), at(t1)
        regions[reg] = {
            "start_s": float(t0),
            "end_s": float(t1),
            "altitude_m": [float(alt[k0]), float(alt[k1])],
            "range_m": [float(rng[k0]), float(rng[k1])],
        }
    return {
        "scenario": name,
        "events": {k: float(ev[k]) for k in JSON_EVENTS},
        "pdi": {"altitude_m": float(alt[k_pdi]), "range_m": float(rng[k_pdi])},
        "vertical_descent_altitude_m": float(alt[k_vd]),
        "touchdown_speed_mps": float(np.linalg.norm(v_rel[k_land])),
        "max_throttle": float(np.max(nominal.throttle[burning])),
        "trn_regions": regions,
    }


def plot_altitude_range(nominal, title=None, ax=None):
    """Altitude (km) vs range to the site (km), range decreasing to the site (Fig. 2 style).

    Shows the flight from the start of TRN region V (60 s before PDI) to landing, with
    PDI, the phase switches and the TRN region boundaries marked. Returns the Figure.
    """
    from matplotlib.figure import Figure

    ev = nominal.events
    alt = nominal.altitude() / 1e3
    rng = nominal.range_to_site() / 1e3
    t = nominal.t
    sel = t >= nominal.trn_regions["V"][0] - 1e-9
    if ax is None:
        ax = Figure(figsize=(8, 4.5)).add_subplot()
    fig = ax.figure
    ax.plot(rng[sel], alt[sel], "-", color="C0", lw=1.5, label="nominal")
    marks = (("pdi", "PDI", "C3"), ("braking_end", "high gate", "C1"),
             ("vertical_descent", "vertical descent", "C2"), ("landing", "touchdown", "k"))
    for key, label, color in marks:
        k = nominal.index(ev[key] + 1e-9)
        ax.plot(rng[k], alt[k], "o", color=color, label=f"{label} ({ev[key] - ev['pdi']:.1f} s)")
    for reg, (t0, _t1) in nominal.trn_regions.items():
        k = nominal.index(t0 + 1e-9)
        ax.plot(rng[k], alt[k], "|", color="0.4", ms=12)
        ax.annotate(reg, (rng[k], alt[k]), textcoords="offset points", xytext=(2, 6),
                    fontsize=8, color="0.3")
    ax.invert_xaxis()
    ax.set_xlabel("range to landing site (km)")
    ax.set_ylabel("altitude (km)")
    ax.set_title(title or f"{nominal.config.name} trajectory: altitude vs range")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return fig


def _name_of(scenario, arg):
    name = getattr(scenario, "name", None)
    if name:
        return name
    base = os.path.basename(os.fspath(arg))
    return base[:-5] if base.endswith(".toml") else base


def _float_opt(text, option):
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{option}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{option}: expected a finite number, got {text!r}")
    return v


def _short(value):
    return ("[" + ", ".join(f"{x:.6g}" for x in value) + "]" if isinstance(value, list)
            else f"{value:.6g}")


def _check_options(args):
    importing = args.action == "import"
    if importing and not args.file:
        raise InputError("import: give the trajectory FILE (lunarnav trajectory import FILE "
                         "--scenario BASE --out DIR)")
    if not importing:
        if args.file:
            raise InputError(f"{args.file!r}: unknown action; did you mean "
                             f"'lunarnav trajectory import {args.file}'?")
        used = [opt for opt, val in (("--events", args.events), ("--site-lat", args.site_lat),
                                     ("--site-lon", args.site_lon),
                                     ("--tolerance", args.tolerance),
                                     ("--refly", args.refly or None)) if val is not None]
        if used:
            raise InputError(f"{', '.join(used)}: import options; use them with "
                             "'lunarnav trajectory import FILE'")
    elif args.nominal:
        raise InputError("--nominal: an import makes a nominal; use --scenario BASE for its "
                         "vehicle and models")
    if (args.site_lat is None) != (args.site_lon is None):
        raise InputError("--site-lat and --site-lon go together")


def run_import(args):
    from lunarnav.io import save_figure
    from trajectory.importer import (CONSISTENCY_TOLERANCE, import_trajectory,
                                     parse_events_arg, write_import)

    base = load_from_args(args)
    site = None
    if args.site_lat is not None:
        site = (_float_opt(args.site_lat, "--site-lat"), _float_opt(args.site_lon, "--site-lon"))
    tol = (CONSISTENCY_TOLERANCE if args.tolerance is None
           else _float_opt(args.tolerance, "--tolerance"))
    sets = parse_sets(args.set)
    imported = import_trajectory(args.file, base, events=parse_events_arg(args.events),
                                 site=site, refly=args.refly, thrust=args.thrust, tolerance=tol,
                                 vehicle_sets=[k for k in sets if k.startswith("vehicle.")])
    nominal = imported.nominal
    name = nominal.config.name
    out = args.out or os.path.join("out", f"trajectory-{name}")
    paths = write_import(imported, out, args.scenario, sets)
    save_figure(plot_altitude_range(nominal, title=f"{name}: altitude vs range to the site"),
                os.path.join(out, figure_file(args, "altitude_range")))
    rep = dict(imported.report, written=paths)
    if args.json:
        print_json(rep)
        return 0
    c = rep["consistency"]
    print(f"imported {rep['source']} ({rep['rows']} rows) as {name!r}: {out}/ "
          f"(nominal.csv, scenario.toml, import.json, {figure_file(args, 'altitude_range')})")
    for note in rep["derived_events"]:
        print(f"  derived  {note}")
    print(f"  consistency  worst {c['residual_mps2']:.3g} m/s^2 after t = {c['worst_t_s']:.6g} s "
          f"({c['position_residual_m']:.3g} m, {c['velocity_residual_mps']:.3g} m/s; tolerance "
          f"{c['tolerance_mps2']:g} m/s^2)")
    if "refly" in rep:
        f = rep["refly"]
        print(f"  re-flown     up to {f['max_position_difference_m']:.3g} m and "
              f"{f['max_velocity_difference_mps']:.3g} m/s from the file (worst at t = "
              f"{f['worst_t_s']:.6g} s), {f['landing_position_difference_m']:.3g} m at landing")
        lim = f["thrust_correction_limits_mps2"]
        print(f"               powered thrust corrected by up to "
              f"{f['max_thrust_correction_mps2']:.3g} m/s^2 at t = "
              f"{f['max_thrust_correction_t_s']:.6g} s, RMS {f['rms_thrust_correction_mps2']:.3g} "
              f"(limits {lim['max']:.3g} max, {lim['rms']:.3g} RMS); {f['coast_rows']} coast "
              "samples kept without thrust")
    if rep["resampled_to_step_s"]:
        print(f"  resampled    onto the {rep['resampled_to_step_s']:g} s grid "
              f"({rep['samples']} samples)")
    st = rep["site"]
    print(f"  site         {st['latitude_deg']:.6f} deg, {st['longitude_deg']:.6f} deg "
          f"({st['from']}); max throttle {rep['max_throttle']:.3f}; attitude {rep['attitude']}")
    veh = rep["vehicle"]
    print("  vehicle      " + ", ".join(
        f"{k.split('.', 1)[1]} = {_short(v['value'])} ({v['from']})" for k, v in veh.items()))
    print(f"  next         lunarnav lincov --scenario {os.path.join(out, 'scenario.toml')}")
    return 0


def run(args):
    from lunarnav.io import save_figure
    from trajectory.design import build_nominal

    _check_options(args)
    if args.action == "import":
        return run_import(args)
    scenario = load_from_args(args)
    name = _name_of(scenario, args.scenario)
    nominal = build_nominal(scenario)
    out = args.out or os.path.join("out", f"trajectory-{name}")
    os.makedirs(out, exist_ok=True)
    nominal.to_csv(os.path.join(out, "nominal.csv"))
    save_figure(plot_altitude_range(nominal, title=f"{name}: altitude vs range to the site"),
                os.path.join(out, figure_file(args, "altitude_range")))
    if args.export:
        from trajectory.importer import export_trajectory

        export_trajectory(nominal, args.export)
    s = summary(nominal, name)
    if args.json:
        print_json(s)
        return 0
    if nominal.info.get("imported"):
        print(f"nominal {name} (imported from {nominal.info['source']}) written to {out}/")
        return 0
    ev = s["events"]
    info = nominal.info
    pdi = ev["pdi"]
    print(f"scenario {name}: nominal written to {out}/ (nominal.csv, "
          f"{figure_file(args, 'altitude_range')})")
    print(f"  deorbit burn  {info['deorbit_dv_mps']:.2f} m/s over {info['deorbit_duration_s']:.1f} s")
    print(f"  PDI           t = {pdi:.1f} s, altitude {s['pdi']['altitude_m'] / 1e3:.2f} km, "
          f"range {s['pdi']['range_m'] / 1e3:.1f} km")
    print(f"  high gate     PDI + {ev['braking_end'] - pdi:.1f} s")
    print(f"  vertical desc PDI + {ev['vertical_descent'] - pdi:.1f} s at "
          f"{s['vertical_descent_altitude_m']:.0f} m")
    print(f"  touchdown     PDI + {ev['landing'] - pdi:.1f} s at {s['touchdown_speed_mps']:.2f} m/s")
    print(f"  powered dv    {info['powered_dv_mps']:.0f} m/s, final/PDI mass "
          f"{info['mass_ratio_powered']:.3f}, max throttle {s['max_throttle']:.3f}")
    for reg, r in s["trn_regions"].items():
        print(f"  TRN {reg:<3}       PDI {r['start_s'] - pdi:+7.1f} .. {r['end_s'] - pdi:+7.1f} s, "
              f"altitude {r['altitude_m'][0] / 1e3:6.2f} -> {r['altitude_m'][1] / 1e3:6.2f} km, "
              f"range {r['range_m'][0] / 1e3:7.2f} -> {r['range_m'][1] / 1e3:7.2f} km")
    return 0
