"""The valid range of every numeric training setting, in one table that the configuration, the CLI (its
flags are the configuration's fields) and the dashboard's widgets all read, and the one place that moves σ
between the algorithms' conventions.

The upper bounds of the sizes come from what the algorithms and a laptop can do, so that a typo is a
one-line error before anything is created instead of a run that sits at "starting" in 8 GB of memory or
aborts inside XLA:

- P ≤ 1,000 pairs: 2,001 episodes per iteration, minutes on the reality models; the (2P, n) candidates of the
  pendulum take 38 MB.
- k ≤ 100 surrogates: the (k, n) history and its QR stay small, and k beyond a few dozen spans directions
  of gradients the policy has long left.
- T_sim ≤ 1,000 shooting steps: each is a DRS forward and backward pass per iteration.
- seed < 2³¹: seeds ``jax.random.key`` and NumPy alike, and the dashboard's widget.
- iterations and the episode budget ≤ 10⁹: the dashboard's "until paused" count.

Importing this module loads nothing heavy (no JAX, no pymunk).
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass

from app.errors import flag

GAP_RANGE = (0.0, 2.0)
"""The pendulum reality model's sim-to-real gap: 0 = the DRS model, 1 = the default rig, 2 = exaggerated."""


@dataclass(frozen=True)
class Limit:
    """The closed range ``[low, high]`` of a setting; ``integer`` settings take whole numbers only."""

    low: float
    high: float
    integer: bool = False

    def describe(self) -> str:
        if self.integer:
            high = "∞" if math.isinf(self.high) else f"{int(self.high)}"
            return f"an integer in [{int(self.low)}, {high}]"
        return f"a number in [{self.low:g}, {self.high:g}]"

    def check(self, name: str, value: object) -> None:
        """``ValueError`` naming ``name``, the value and the range unless ``value`` lies in it."""
        if self.integer:
            valid = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        else:
            valid = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
        if not valid or not self.low <= value <= self.high:
            raise ValueError(f"{name} = {value!r} is invalid: must be {self.describe()}")

    def clamp(self, value: float) -> float | int:
        clamped = min(max(value, self.low), self.high)
        return round(clamped) if self.integer else clamped


LIMITS: dict[str, Limit] = {
    "alpha": Limit(0.0, 1.0),
    "sigma": Limit(1e-6, 10.0),
    "beta": Limit(1e-3, 100.0),
    "lr": Limit(1e-6, 10.0),
    "sim_lr": Limit(1e-6, 10.0),
    "gap": Limit(*GAP_RANGE),
    "pairs": Limit(1, 1_000, integer=True),
    "k": Limit(1, 100, integer=True),
    "sim_steps": Limit(1, 1_000, integer=True),
    "iterations": Limit(0, 10**9, integer=True),
    "episodes_budget": Limit(1, 10**9, integer=True),
    "seed": Limit(0, 2**31 - 1, integer=True),
    "probe_sigma": Limit(1e-6, 10.0),
    "probe_pairs": Limit(1, 100, integer=True),
}
"""Field name -> its valid range; the ``OPTIONAL_SETTINGS`` may also be None."""
REPLAY_SPEED = Limit(0.0, 4.0)
"""The dashboard's replay speed (its slider, ``--replay-speed``): scene seconds per wall-clock second;
0 freezes the replay."""
OPTIONAL_SETTINGS = ("episodes_budget", "sim_lr", "probe_pairs")
"""None means: no budget; the shooting optimiser's lr is --lr; adaptive α probes k + 1 pairs."""


def check_setting(name: str, value: object) -> None:
    """``ValueError`` naming the flag of field ``name`` unless ``value`` is in its range."""
    LIMITS[name].check(flag(name), value)


def require_count(name: str, value: object, minimum: int = 1, maximum: int | None = None) -> None:
    """An integer flag of a command (``--seeds``, ``--jobs``...) in ``[minimum, maximum]``."""
    Limit(minimum, math.inf if maximum is None else maximum, integer=True).check(name, value)


# σ conventions (see TrainConfig): Guided-ES's σ is the perturbation's total norm (E‖ε‖² = σ²), Vanilla-ES's
# and CMA-ES's is per coordinate (E‖ε‖² = nσ²). GD samples nothing; it carries σ as a norm, so that a trip
# through GD changes nothing.
PER_COORDINATE_SIGMA = ("vanilla", "cma")


def perturbation_norm(sigma: float, algo: str, n: int) -> float:
    """The typical norm of a perturbation that ``algo`` draws with ``sigma`` over ``n`` parameters."""
    return sigma * math.sqrt(n) if algo in PER_COORDINATE_SIGMA else sigma


def sigma_for(norm: float, algo: str, n: int) -> tuple[float, bool]:
    """``algo``'s σ for perturbations of typical norm ``norm``, clamped into the σ range, and whether it
    had to be clamped."""
    sigma = norm / math.sqrt(n) if algo in PER_COORDINATE_SIGMA else norm
    clamped = LIMITS["sigma"].clamp(sigma)
    return clamped, clamped != sigma


# A rig port typed into the dashboard or given to --port reaches pyserial's ``serial_for_url``, whose
# ``spy://`` handler opens any path for writing (``spy:///dev/ttyACM0?file=notes.txt`` truncates
# notes.txt) and whose ``alt://`` handler picks an implementation class. Only these schemes reach a
# serial device over the network or loop back to the caller; anything else must be the absolute path of a
# device (a Windows COM port), which the driver opens only if it is a character device.
PORT_URL_SCHEMES = ("socket", "rfc2217", "loop")
WINDOWS_PORT = re.compile(r"COM[1-9][0-9]{0,2}", re.IGNORECASE)
MAX_PORT_LENGTH = 256


def check_port(port: object) -> None:
    """``ValueError`` unless ``port`` is an absolute device path (/dev/ttyACM0, COM3) or a URL of
    ``PORT_URL_SCHEMES``."""
    valid_schemes = ", ".join(f"{scheme}://" for scheme in PORT_URL_SCHEMES)
    problem = f"must be a device path (/dev/ttyACM0, COM3) or a {valid_schemes} URL"
    if not isinstance(port, str) or not port or len(port) > MAX_PORT_LENGTH or not port.isprintable():
        raise ValueError(f"--port = {port!r} is invalid: {problem}")
    scheme, separator, _ = port.partition("://")
    if separator:
        if scheme.lower() not in PORT_URL_SCHEMES:
            raise ValueError(f"--port = {port!r} is invalid: {scheme}:// is not allowed; {problem}")
        return
    if not (port.startswith("/") or WINDOWS_PORT.fullmatch(port)):
        raise ValueError(f"--port = {port!r} is invalid: {problem}")
