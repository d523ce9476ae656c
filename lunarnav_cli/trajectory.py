"""``lunarnav trajectory``: fly a scenario's nominal trajectory, write it and plot it.

Writes ``nominal.csv`` (:meth:`trajectory.nominal.NominalTrajectory.to_csv`) and
``altitude_range.png`` (altitude vs range to the site, the paper's Fig. 2 style) to
``--out`` (default ``out/trajectory-<name>``); ``--json`` prints the summary of
:func:`summary` as JSON, otherwise a short human-readable summary.
"""

import json
import os

from lunarnav_cli._common import add_command, add_scenario_args, load_from_args

#: Events reported by ``--json`` (s from deorbit start).
JSON_EVENTS = ("deorbit", "pdi", "braking_end", "vertical_descent", "landing")


def add_parser(subparsers):
    p = add_command(
        subparsers, "trajectory", "fly the nominal (reference) trajectory of a scenario",
        "Fly the scenario's nominal deorbit, coast and powered descent with point-mass + J2 "
        "gravity and Moon rotation; write nominal.csv and altitude_range.png.",
        ["lunarnav trajectory --scenario high --json",
         "lunarnav trajectory --scenario low --set trajectory.pdi_range_km=300"])
    add_scenario_args(p, "out/trajectory-<name>")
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


def run(args):
    from lunarnav.io import save_figure
    from trajectory.design import build_nominal

    scenario = load_from_args(args)
    name = _name_of(scenario, args.scenario)
    nominal = build_nominal(scenario)
    out = args.out or os.path.join("out", f"trajectory-{name}")
    os.makedirs(out, exist_ok=True)
    nominal.to_csv(os.path.join(out, "nominal.csv"))
    save_figure(plot_altitude_range(nominal, title=f"{name}: altitude vs range to the site"),
                os.path.join(out, "altitude_range.png"))
    s = summary(nominal, name)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    ev = s["events"]
    info = nominal.info
    pdi = ev["pdi"]
    print(f"scenario {name}: nominal written to {out}/ (nominal.csv, altitude_range.png)")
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
