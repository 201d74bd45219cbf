"""``lpv-mpc identify``: fit the controller model's parameters to a recorded run.

    lpv-mpc identify BAG... --out FILE.yaml [--mass M --lf A --lr B] [--fit-servo] [--fit-delay]

What is fitted: the front and rear cornering stiffnesses Cf, Cr and the yaw inertia Iz of the
linear-tyre bicycle model (mass and geometry are given: they are measured, not identified), and,
when asked, the time constant of a first-order steering servo and a pure actuation delay. The
criterion is the least-squares one-step prediction error of the lateral states (Vy, yaw rate) over
every control period of the recorded runs: from each recorded state x_k the model (RK4, the
command in force held over the period, through the servo and delay when fitted) predicts x_{k+1},
which is compared with the recorded x_{k+1}; scipy's ``least_squares`` minimises the sum of squares
(each state's residual scaled by the spread of its recorded one-step increments). The delay is a
whole number of control periods (grid search); the other parameters are continuous.

The fit reports the residual RMS of each state, the standard error of each parameter (from the
Gauss-Newton covariance at the optimum) and the model's steady-state yaw-rate gain at the run's
speeds, and writes a controller parameter file (``controller: ros__parameters:``) that
``--params-file`` / ``config_path`` loaders accept, with the fit in a comment.

A suitable run: ``lpv-mpc run --scenario excite --bag DIR`` (or ``lpv-mpc sim --scenario excite``):
a slalom whose frequency sweeps 0.1 -> 0.8 Hz at 15 m/s with about 2 m/s^2 of lateral
acceleration, so the tyres stay in their linear range. No ROS imports.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from av_foundation.layout import STATE_NAMES
from av_foundation.model import rk4_step
from av_foundation.params import ParameterError, VehicleParams

FIT_STATES = (1, 3)            # Vy, yaw rate: the states the tyre and inertia parameters drive


class IdentifyError(ValueError):
    """The data cannot identify the model (too short, no excitation, bad values)."""


@dataclass
class Dataset:
    """One run: state stamps t (N,) [s], states (N, 6), and the command in force over each
    period inputs (N-1, 2)."""
    t: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    name: str = "run"

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        self.states = np.asarray(self.states, dtype=float)
        self.inputs = np.asarray(self.inputs, dtype=float)
        n = self.t.shape[0]
        if self.states.shape != (n, 6) or self.inputs.shape != (n - 1, 2):
            raise IdentifyError(f"{self.name}: need t (N,), states (N, 6), inputs (N-1, 2); got "
                                f"{self.t.shape}, {self.states.shape}, {self.inputs.shape}")
        if n < 20:
            raise IdentifyError(f"{self.name}: {n} states are too few to identify anything (need >= 20)")
        ok = np.isfinite(self.t) & np.all(np.isfinite(self.states), axis=1)
        if not np.all(ok) or not np.all(np.isfinite(self.inputs)):
            raise IdentifyError(f"{self.name}: non-finite states or commands")
        if np.any(np.diff(self.t) <= 0):
            raise IdentifyError(f"{self.name}: state stamps are not strictly increasing")


@dataclass
class Fit:
    vehicle: VehicleParams
    servo_tau: float               # [s], 0 = no servo fitted
    delay: float                   # [s]
    std_error: dict                # parameter -> standard error (same unit)
    residual_rms: dict             # state name -> RMS one-step prediction error
    cost: float
    samples: int
    yaw_rate_gain: dict = field(default_factory=dict)  # speed [m/s] -> r/delta [1/s]

    def summary(self) -> str:
        v = self.vehicle
        lines = [f"samples: {self.samples} one-step predictions",
                 f"cornering_front = {v.cornering_front:.1f} N/rad (+- {self.std_error['cornering_front']:.1f})",
                 f"cornering_rear  = {v.cornering_rear:.1f} N/rad (+- {self.std_error['cornering_rear']:.1f})",
                 f"inertia_z       = {v.inertia_z:.1f} kg m^2 (+- {self.std_error['inertia_z']:.1f})"]
        if self.servo_tau > 0:
            lines.append(f"servo_tau       = {self.servo_tau:.4f} s (+- {self.std_error['servo_tau']:.4f})")
        lines.append(f"delay           = {self.delay:.3f} s")
        lines.append("one-step RMS: " + ", ".join(f"{k} {val:.3g}" for k, val in self.residual_rms.items()))
        lines.append("yaw-rate gain r/delta: " + ", ".join(f"{s:g} m/s: {g:.3f} 1/s"
                                                        for s, g in self.yaw_rate_gain.items()))
        return "\n".join(lines)


def yaw_rate_gain(v: VehicleParams, speed: float) -> float:
    """Steady-state yaw rate per radian of front steering of the linear bicycle model at ``speed``:
    r / delta = u / (L + K u^2) with the understeer gradient K = m / L (lr / Cf - lf / Cr)."""
    L = v.lf + v.lr
    k = v.mass / L * (v.lr / v.cornering_front - v.lf / v.cornering_rear)
    return speed / (L + k * speed * speed)


def applied_steering(delta_cmd: np.ndarray, dt: np.ndarray, tau: float, delay_steps: int) -> np.ndarray:
    """The mean road-wheel angle over each period when the commands pass through a pure delay of
    ``delay_steps`` periods and a first-order servo (time constant ``tau``; 0 = none), starting at
    rest at the first command. The mean of the exponential response is the zero-order-hold input
    that gives the same integrated steering over the period."""
    n = delta_cmd.shape[0]
    cmd = np.concatenate([np.full(delay_steps, delta_cmd[0]), delta_cmd])[:n] if delay_steps else delta_cmd
    if tau <= 0:
        return cmd.copy()
    out = np.empty(n)
    d = float(cmd[0])
    for k in range(n):
        e = math.exp(-dt[k] / tau)
        target = float(cmd[k])
        out[k] = target + (d - target) * tau / dt[k] * (1.0 - e)
        d = target + (d - target) * e
    return out


class _Problem:
    def __init__(self, datasets, base: VehicleParams, fit_servo: bool, delay_steps: int):
        self.datasets = datasets
        self.base = base
        self.fit_servo = fit_servo
        self.delay_steps = delay_steps
        inc = np.concatenate([np.diff(d.states[:, list(FIT_STATES)], axis=0) for d in datasets])
        scale = np.std(inc, axis=0)
        if np.any(scale <= 1e-12):
            raise IdentifyError("the runs do not excite the lateral dynamics (Vy and yaw rate never change): "
                                "record an excitation run (lpv-mpc run --scenario excite)")
        self.scale = scale
        self.names = ["cornering_front", "cornering_rear", "inertia_z"] + (["servo_tau"] if fit_servo else [])

    def unpack(self, theta):
        v = dataclasses.replace(self.base, cornering_front=float(math.exp(theta[0])),
                                cornering_rear=float(math.exp(theta[1])), inertia_z=float(math.exp(theta[2])))
        tau = float(math.exp(theta[3])) if self.fit_servo else 0.0
        return v, tau

    def residuals(self, theta) -> np.ndarray:
        try:
            v, tau = self.unpack(theta)
        except ParameterError:
            return np.full(self.size, 1e3)
        out = []
        for d in self.datasets:
            dt = np.diff(d.t)
            delta = applied_steering(d.inputs[:, 0], dt, tau, self.delay_steps)
            a = d.inputs[:, 1]
            if self.delay_steps:
                a = np.concatenate([np.full(self.delay_steps, a[0]), a])[:a.shape[0]]
            r = np.empty((dt.shape[0], len(FIT_STATES)))
            for k in range(dt.shape[0]):
                x = d.states[k]
                if x[0] < 0.5:
                    r[k] = 0.0
                    continue
                xn = rk4_step(x, (delta[k], a[k]), float(dt[k]), v, 2)
                for j, s in enumerate(FIT_STATES):
                    r[k, j] = xn[s] - d.states[k + 1, s]
            out.append((r / self.scale).ravel())
        res = np.concatenate(out)
        res[~np.isfinite(res)] = 1e3
        return res

    @property
    def size(self) -> int:
        return sum((d.t.shape[0] - 1) * len(FIT_STATES) for d in self.datasets)


def fit(datasets, base: VehicleParams | None = None, *, fit_servo: bool = False, fit_delay: bool = False,
        max_delay: float = 0.3, speeds=(10.0, 15.0, 20.0)) -> Fit:
    """Fit Cf, Cr, Iz (and the servo time constant / the delay when asked) to ``datasets``
    (:class:`Dataset`); mass and geometry come from ``base`` (default: the shipped vehicle)."""
    from scipy.optimize import least_squares
    datasets = list(datasets)
    if not datasets:
        raise IdentifyError("no runs given")
    base = base or VehicleParams()
    ts = float(np.median(np.concatenate([np.diff(d.t) for d in datasets])))
    delays = range(0, int(round(max_delay / ts)) + 1) if fit_delay else (0,)
    best = None
    for nd in delays:
        prob = _Problem(datasets, base, fit_servo, nd)
        theta0 = [math.log(base.cornering_front), math.log(base.cornering_rear), math.log(base.inertia_z)]
        lo = [math.log(1e3), math.log(1e3), math.log(50.0)]
        hi = [math.log(1e6), math.log(1e6), math.log(1e5)]
        if fit_servo:
            theta0.append(math.log(0.05))
            lo.append(math.log(1e-3))
            hi.append(math.log(2.0))
        sol = least_squares(prob.residuals, theta0, bounds=(lo, hi), x_scale=1.0, diff_step=1e-4,
                            xtol=1e-10, ftol=1e-12, max_nfev=200)
        cost = float(np.sum(sol.fun ** 2))
        if best is None or cost < best[0] - 1e-12:
            best = (cost, nd, prob, sol)
    cost, nd, prob, sol = best
    vehicle, tau = prob.unpack(sol.x)
    # standard errors: covariance sigma^2 (J'J)^-1 in log parameters, mapped to the parameters
    m, p = sol.fun.shape[0], sol.x.shape[0]
    sigma2 = cost / max(1, m - p)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * sigma2
        se_log = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        se_log = np.full(p, math.inf)
    values = np.exp(sol.x)
    std = {name: float(val * s) for name, val, s in zip(prob.names, values, se_log)}
    res = sol.fun.reshape(-1, len(FIT_STATES)) * prob.scale
    rms = {STATE_NAMES[s]: float(np.sqrt(np.mean(res[:, j] ** 2))) for j, s in enumerate(FIT_STATES)}
    return Fit(vehicle=vehicle, servo_tau=tau, delay=nd * ts, std_error=std, residual_rms=rms, cost=cost,
               samples=m // len(FIT_STATES),
               yaw_rate_gain={float(s): yaw_rate_gain(vehicle, s) for s in speeds})


def dataset_from_bag(bag_dir, vehicle: VehicleParams | None = None) -> Dataset:
    """States at their stamps and the command in force over each period, from a bag's
    /vehicle/state and /control/command (the report's alignment: a command answers the state it
    is stamped with), of any command type the controller publishes (JointState, Ackermann,
    Autoware: :class:`lpv_mpc_av.bag.reader.CommandSeries`). Ackermann and Autoware commands carry
    the net acceleration dVx/dt: it becomes the model's input a at the state it answers through
    the inverse the plant applies (:func:`av_foundation.ros.commands.input_acceleration`) with
    ``vehicle`` (default: config/controller.yaml's), the parameters the controller computed it
    with. Only Vx depends on a: the lateral fit barely depends on that choice."""
    from av_foundation.ros.commands import JOINT_STATE, input_acceleration
    from lpv_mpc_av import report
    from lpv_mpc_av.bag.reader import load_run
    run = load_run(bag_dir)
    arr = report.run_arrays(run)
    inputs = np.array(arr["inputs"], dtype=float)
    if run.command.command_type != JOINT_STATE:
        v = vehicle if vehicle is not None else _config_vehicle()
        states = arr["states"]
        for k in range(inputs.shape[0]):
            if np.all(np.isfinite(inputs[k])):
                inputs[k, 1] = input_acceleration(states[k], inputs[k, 0], inputs[k, 1], v)
    return Dataset(t=arr["t"], states=arr["states"], inputs=inputs, name=str(bag_dir))


def _config_vehicle() -> VehicleParams:
    from av_foundation.params import config_path, controller_config_from_params, load_ros_params
    return controller_config_from_params(load_ros_params(config_path("controller.yaml"), "controller")).vehicle


def write_params(fit_result: Fit, path, base_params: dict | None = None) -> pathlib.Path:
    """A controller parameter file with the identified vehicle (and delay) over ``base_params``."""
    import yaml
    path = pathlib.Path(path)
    params = dict(base_params or {})
    v = fit_result.vehicle
    params.update({f.name: float(getattr(v, f.name)) for f in dataclasses.fields(v)})
    if fit_result.delay > 0:  # the controller compensates the identified dead time
        params["actuation_delay"] = float(round(fit_result.delay, 4))
    if fit_result.servo_tau > 0:  # and predicts with the identified servo (docs/robust.md)
        params["servo_tau"] = float(round(fit_result.servo_tau, 4))
    header = "# identified by lpv-mpc identify\n" + "".join(f"# {line}\n" for line in fit_result.summary().splitlines())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(header + yaml.safe_dump({"controller": {"ros__parameters": params}}, sort_keys=False))
    return path


def configure_parser(p):
    p.add_argument("bags", nargs="+", help="bag directories with /vehicle/state and /control/command (JointState, "
                   "AckermannDriveStamped or autoware Control)")
    p.add_argument("--out", required=True, help="controller parameter file to write (YAML)")
    p.add_argument("--mass", type=float, default=None, help="vehicle mass [kg] (default: config/controller.yaml)")
    p.add_argument("--lf", type=float, default=None, help="CG to front axle [m]")
    p.add_argument("--lr", type=float, default=None, help="CG to rear axle [m]")
    p.add_argument("--fit-servo", action="store_true", help="also fit a first-order steering servo's time constant")
    p.add_argument("--fit-delay", action="store_true", help="also fit an actuation delay (whole control periods)")
    p.add_argument("--max-delay", type=float, default=0.3, help="largest delay tried [s]")


def run(args) -> int:
    import sys
    from lpv_mpc_av.bag.errors import BagError
    from av_foundation.params import config_path, controller_config_from_params, load_ros_params
    from lpv_mpc_av.report import ReportError
    try:
        base_params = load_ros_params(config_path("controller.yaml"), "controller")
        base = controller_config_from_params(base_params).vehicle
        kw = {k: getattr(args, k) for k in ("mass", "lf", "lr") if getattr(args, k) is not None}
        base = dataclasses.replace(base, **{"mass": kw.get("mass", base.mass), "lf": kw.get("lf", base.lf),
                                            "lr": kw.get("lr", base.lr)})
        data = [dataset_from_bag(b, base) for b in args.bags]
        result = fit(data, base, fit_servo=args.fit_servo, fit_delay=args.fit_delay, max_delay=args.max_delay)
    except (IdentifyError, ParameterError, BagError, ReportError, OSError) as exc:
        print(f"lpv-mpc identify: {exc}", file=sys.stderr)
        return 2
    out = write_params(result, args.out, base_params)
    print(result.summary())
    print(f"wrote {out}")
    return 0
