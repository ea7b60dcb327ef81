"""The diffusion parts' configs, as recipes name them under a stage's ``init_args``:

- ``diffusion`` (:class:`DiffusionConfig`): the schedule and what the denoiser outputs, fixed by Stage 0
  and read from its checkpoint by the adaptation stages;
- ``losses`` (:class:`LossConfig`): the λs of the x0 loss (Supplementary eq. "final loss");
- ``sampling`` (:class:`SamplingConfig`): how ``predict_step`` and validation samples are drawn.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from sceneadapt.config import Config, at_least
from sceneadapt.diffusion.guidance import check_interval
from sceneadapt.diffusion.parameterisation import PARAMETERISATIONS
from sceneadapt.diffusion.samplers import SAMPLERS
from sceneadapt.diffusion.schedule import SPACINGS
from sceneadapt.motion.warp import KEYFRAME_WARPS

NOISE_SCHEDULES = ("cosine", "linear")


@dataclass(frozen=True)
class DiffusionConfig(Config):
    """``steps``: T (MDM: 1000, cosine); ``noise_schedule``: ``"cosine"`` (MDM) or ``"linear"`` (DDPM);
    ``parameterisation``: ``"x0"`` (MDM's and the paper's; what MDM weights expect) or ``"edm"``
    (c_skip/c_out/c_in preconditioning, :mod:`sceneadapt.diffusion.parameterisation`); ``sigma_data``: σ_d
    of the ``"edm"`` form."""

    steps: int = 1000
    noise_schedule: str = "cosine"
    parameterisation: str = "x0"
    sigma_data: float = 1.0

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"DiffusionConfig.steps must be >= 1, got {self.steps}")
        if self.noise_schedule not in NOISE_SCHEDULES:
            raise ValueError(f"DiffusionConfig.noise_schedule must be one of {' | '.join(NOISE_SCHEDULES)}, got {self.noise_schedule!r}")
        if self.parameterisation not in PARAMETERISATIONS:
            raise ValueError(f"DiffusionConfig.parameterisation must be one of {' | '.join(PARAMETERISATIONS)}, "
                             f"got {self.parameterisation!r}")


@dataclass(frozen=True)
class LossConfig(Config):
    """``L = L_t2m + λ_joints L_joints + λ_vel L_vel`` (paper: λ 1 and 100)."""

    lambda_joints: float = 1.0
    lambda_vel: float = 100.0

    def __post_init__(self) -> None:
        for name in ("lambda_joints", "lambda_vel"):
            at_least(f"LossConfig.{name}", getattr(self, name), 0.0)


@dataclass(frozen=True)
class SamplingConfig(Config):
    """What a stage's ``predict_step`` (and Stage 0's validation samples) use: ``steps`` respaced steps of
    ``sampler`` (ddim | ddpm | dpm++2m) at the timesteps ``spacing`` places (uniform | quadratic |
    logsnr | karras; ``uniform`` is MDM's, docs/sampling.md "Timestep spacing"), text guidance ``w_t`` (MDM's 2.5; Stages 0 and 2) and scene
    guidance ``w_s`` (Stage 2), and ``guidance_interval`` ``[σ_lo, σ_hi]``: guidance only at the steps whose
    σ = √((1−ᾱ)/ᾱ) lies in ``(σ_lo, σ_hi]``, the text term alone elsewhere (None: every step;
    Kynkäänniemi et al. 2024). Stage 1 samples conditionally (no guidance weights). ``keyframe_warp``
    (none | root | all; ``none``: the paper's sampling): every x̂0 of a run with keyframes is warped
    through them on the root channels or on all (docs/sampling.md "Keyframe motion warping").
    ``anchor_start``: every x̂0 of a sample whose frame 0 is not a keyframe is moved rigidly so that its
    first frame lies at the canonical start pose, the evaluation's start position and heading
    (docs/sampling.md "Start-pose anchoring"; False: the root's start is left to the model)."""

    steps: int = 50
    sampler: str = "ddim"
    spacing: str = "uniform"
    w_t: float = 2.5
    w_s: float = 0.5
    guidance_interval: Optional[tuple[float, float]] = None
    keyframe_warp: str = "none"
    anchor_start: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "guidance_interval", check_interval(self.guidance_interval, "SamplingConfig.guidance_interval"))
        if self.sampler not in SAMPLERS:
            raise ValueError(f"SamplingConfig.sampler must be one of {' | '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.spacing not in SPACINGS:
            raise ValueError(f"SamplingConfig.spacing must be one of {' | '.join(SPACINGS)}, got {self.spacing!r}")
        if self.keyframe_warp not in KEYFRAME_WARPS:
            raise ValueError(f"SamplingConfig.keyframe_warp must be one of {' | '.join(KEYFRAME_WARPS)}, "
                             f"got {self.keyframe_warp!r}")
        for name, low in (("steps", 1), ("w_t", 0.0), ("w_s", 0.0)):
            at_least(f"SamplingConfig.{name}", getattr(self, name), low)
