"""The body-mass polytope: two vertices ms_min, ms_max with the model affine in 1/ms (paper Section 4)."""

from __future__ import annotations

from suspension_core.params import DesignSpec, VehicleParams
from vehicle.halfcar import PreviewModel, half_car, preview_model

__all__ = ["vertex_masses", "vertex_models", "lambda1", "model_at"]


def vertex_masses(spec: DesignSpec) -> tuple[float, float]:
    """(ms_min, ms_max)."""
    return (spec.ms_min, spec.ms_max)


def lambda1(ms: float, spec: DesignSpec) -> float:
    """Weight of the ms_min vertex: (1/ms - 1/ms_max)/(1/ms_min - 1/ms_max); 0.45 at 690 kg."""
    if spec.ms_min == spec.ms_max:  # degenerate polytope: both vertices are the nominal model
        return 1.0
    return (1.0 / ms - 1.0 / spec.ms_max) / (1.0 / spec.ms_min - 1.0 / spec.ms_max)


def model_at(p: VehicleParams, spec: DesignSpec, ms: float, preview: bool) -> PreviewModel:
    """Design model (preview-augmented or plain) at body mass ``ms``; C2 uses the nominal static loads."""
    car = half_car(p, ms, q1=spec.q1, q2=spec.q2, zmax=spec.zmax, umax=spec.umax, static_mass=p.ms)
    return preview_model(car, p.preview_delay if preview else None)


def vertex_models(p: VehicleParams, spec: DesignSpec, preview: bool) -> list[PreviewModel]:
    """The design model at both polytope vertices."""
    return [model_at(p, spec, m, preview) for m in vertex_masses(spec)]
