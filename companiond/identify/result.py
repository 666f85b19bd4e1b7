"""The result of an identification: the identified airframe with its uncertainties."""

from __future__ import annotations

from dataclasses import dataclass, field

from companiond.model.airframe import Airframe
from companiond.model.servos import THROW_KEY

__all__ = ["Identified"]


@dataclass(frozen=True)
class Identified:
    """Result of :func:`companiond.identify.fit.identify_flight`.

    Attributes
    ----------
    airframe : the template with the identified coefficients.
    values, sigma : identified coefficient -> value, standard error (1 sigma, coloured-residual
        corrected).
    r2 : equation -> equation-error coefficient of determination.
    held : coefficient -> why it kept the template's value (not excited, collinear, unresolved).
    method : how the values were obtained (filter, output error accepted or not, costs).
    """

    airframe: Airframe
    values: dict[str, float]
    sigma: dict[str, float]
    r2: dict[str, float]
    n_samples: int
    source: str
    held: dict[str, str] = field(default_factory=dict)
    method: dict = field(default_factory=dict)

    def worse_than_template(self) -> str | None:
        """One line saying the identified airframe fits its own data worse than the template
        (diagnose's windowed cost, the same windows and wind for both); None when it does not."""
        before = self.method.get("template_window_cost")
        after = self.method.get("identified_window_cost")
        if before is None or after is None or not after > before:
            return None
        return (f"the identified airframe fits {self.source} worse than the template ({after:.4g} vs "
                f"{before:.4g} x the noise on the same windows): not written")

    def comments(self) -> dict[str, str]:
        out = {}
        how = "equation + output error" if self.method.get("output_error") == "accepted" else \
            "equation error"
        def key(k):
            if k == "propulsion.thrust_gain":
                return "propulsion.C_T0"
            if k == "propulsion.speed_gain":
                return "propulsion.C_T1"
            return k if "." in k else f"aero.{k}"

        for k, why in self.held.items():
            out[key(k)] = (f"not identified: {why}" if why.startswith("not resolved by the flight")
                           else f"template value kept: {why}")
        for k, v in self.sigma.items():
            if k.startswith("servos.") and k.endswith(".asymmetry"):
                surface = k.split(".")[1]
                out[f"actuators.{THROW_KEY[surface]}"] = (
                    f"larger side's throw: the {surface} deflects delta (1 {self.values[k]:+.3f} "
                    f"sign(delta)) +- {v:.2g} per logged delta, servo endpoints moved to match; "
                    f"identified by {how} from {self.source}")
            elif k == "propulsion.thrust_gain":
                out[key(k)] = (f"C_T0..C_T2 scaled by {self.values[k]:.3f} +- {v:.2g} (thrust at every "
                               f"advance ratio), identified by {how} from {self.source}")
            elif k == "propulsion.speed_gain":
                out[key(k)] = (f"C_T1, C_T2 scaled by {self.values[k]:.3f} +- {v:.2g} (fall of "
                               f"thrust with airspeed), identified by {how} from {self.source}")
            else:
                out[key(k)] = f"identified by {how} from {self.source}: +- {v:.3g} (1 sigma)"
        return out

    def summary_dict(self) -> dict:
        return {"source": self.source, "samples": self.n_samples,
                "coefficients": {k: {"value": round(self.values[k], 5), "sigma": round(self.sigma[k], 5)}
                                 for k in self.sigma},
                "held": dict(self.held),
                "r2": {k: round(v, 3) for k, v in self.r2.items()},
                "method": dict(self.method)}
