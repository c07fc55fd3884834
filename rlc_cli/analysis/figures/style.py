"""One style for every figure of `rlc plot`: the rc settings, a fixed colour per method (the same in every figure and
every sweep), line styles for a method's variants, the axis units (the run's own, summary.json), and the two figure
legends (methods on top, the key of the black/grey lines on the right, both outside the axes)."""

from __future__ import annotations

import contextlib
import hashlib

import matplotlib

matplotlib.use("Agg")  # files only, never a display
import matplotlib.pyplot as plt  # noqa: E402

RC = {"figure.dpi": 120, "savefig.dpi": 300, "font.size": 8, "axes.titlesize": 8, "axes.labelsize": 8,
      "legend.fontsize": 7.5, "xtick.labelsize": 7, "ytick.labelsize": 7, "axes.grid": True, "grid.alpha": 0.3,
      "grid.linewidth": 0.5, "axes.spines.top": False, "axes.spines.right": False, "legend.frameon": False,
      "lines.linewidth": 1.2, "pdf.fonttype": 42, "ps.fonttype": 42, "svg.fonttype": "none",
      "axes.formatter.useoffset": False}

# a fixed colour per built-in controller (Okabe-Ito and tab10 hues, distinguishable in print); oracles in black
METHOD_COLORS = {"lambda_tube": "#0072B2", "robust_tube": "#D55E00", "nominal_mpc": "#009E73",
                 "homothetic_tube": "#CC79A7", "efficient_homothetic": "#E69F00", "flexible_tube": "#56B4E9",
                 "raempc": "#0072B2", "rempc": "#D55E00", "sqp_ilc": "#0072B2", "raeilc": "#0072B2",
                 "adaptive_mpc_shrinking": "#D55E00"}
ORACLE_COLOR = "#000000"
EXTRA = ("#8c564b", "#7f7f7f", "#bcbd22", "#17becf", "#9467bd", "#e377c2", "#2ca02c", "#1f77b4")
VARIANT_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 2)))
KEY = {"constraint": dict(color="#c0392b", lw=0.9, ls="--"), "reference": dict(color="#555555", lw=0.9, ls=":"),
       "truth": dict(color="black", lw=1.1, ls=(0, (1, 1))),
       "reference point": dict(color="#555555", marker="x", ms=6, ls="")}

# the units of the plants' names for runs made before summary.json stored the model's own ("units", declared by
# each plant's model: core.models.units_of); only those old runs are labelled from this table
_QUAD = {"x": "m", "y": "m", "z": "m", "vx": "m/s", "vy": "m/s", "vz": "m/s", "z_dot": "m/s", "roll": "rad",
         "pitch": "rad", "yaw": "rad", "p": "rad/s", "q": "rad/s", "r": "rad/s", "thrust": "N", "f1": "N", "f2": "N",
         "f3": "N", "f4": "N", "inv_mass": "1/kg", "eps_over_mass": "1/kg", "wind_ax": "m/s^2", "wind_ay": "m/s^2",
         "wind_az": "m/s^2"}
OLD_RUN_UNITS = {"quadrotor": _QUAD, "quadrotor_altitude": _QUAD, "quadrotor_decoupled": _QUAD,
                 # cart_pendulum: sec. 4.5 of the dissertation (force u, the drag theta is a coefficient)
                 "cart_pendulum": {"phi": "rad", "phi_dot": "rad/s", "p": "m", "p_dot": "m/s", "u": "N"},
                 # brake: x the wheel's velocity, u1 the brake's normal force, u2 the engine force (sec. 3.6)
                 "brake": {"v": "m/s", "brake": "N", "engine": "N"},
                 "mass_spring_damper": {"p1": "m", "p2": "m", "v1": "m/s", "v2": "m/s", "u": "N", "tau": "s",
                                        "y": "m"}}
DIMENSIONLESS = "-"  # the linear and control-affine examples, efficiencies, cost
_POWERS = {"^2": "²", "^3": "³", "^-1": "⁻¹", "^-2": "⁻²"}


def unit(plant: str, name: str, units: dict | None = None) -> str:
    """The unit of a state, input or parameter name as printed on an axis: the run's own (`units`, from its
    summary.json) where it has them, else (runs made before they were stored) the table above; "m/s^2" as m/s²."""
    if units:
        u = str(units.get(name, DIMENSIONLESS))
    elif name.startswith("eps_") and name != "eps_over_mass" or name == "eps":
        u = DIMENSIONLESS
    else:
        u = OLD_RUN_UNITS.get(plant, {}).get(name, DIMENSIONLESS)
    for power, sup in _POWERS.items():
        u = u.replace(power, sup)
    return u


def axis_label(plant: str, name: str, what: str | None = None, units: dict | None = None) -> str:
    """`z [m]`, `theta inv_mass [1/kg]`: every axis carries its unit in brackets (`unit`)."""
    text = name if what is None else f"{what} {name}"
    return f"{text} [{unit(plant, name, units)}]"


def method_color(method: str) -> str:
    if method.endswith("(oracle)"):
        return ORACLE_COLOR
    if method in METHOD_COLORS:
        return METHOD_COLORS[method]
    return EXTRA[int(hashlib.sha1(method.encode()).hexdigest(), 16) % len(EXTRA)]  # a plugin: stable per name


@contextlib.contextmanager
def styled():
    with plt.rc_context(RC):
        yield


def method_legend(fig, handles: dict, top: float = 1.0) -> None:
    """The legend of the methods, one entry per group (in method order), above the axes."""
    if not handles:
        return
    ncol = min(len(handles), 4 if len(handles) > 4 else len(handles))
    leg = fig.legend(list(handles.values()), list(handles.keys()), loc="lower center", bbox_to_anchor=(0.5, top),
                     ncol=ncol, handlelength=2.2, columnspacing=1.4)
    leg.set_gid("methods")


def key_legend(fig, used: dict) -> None:
    """The key of the non-method lines (constraint, reference, truth), right of the axes."""
    if not used:
        return
    from matplotlib.lines import Line2D
    handles = [Line2D([], [], **KEY[k]) for k in used]
    leg = fig.legend(handles, list(used.values()), loc="upper left", bbox_to_anchor=(1.0, 1.0), handlelength=2.2)
    leg.set_gid("key")
