"""sceneadapt.diffusion: the schedule, the denoiser parameterisation, x0 losses, DDPM/DDIM/DPM-Solver++(2M)
samplers, the sampler quality table their defaults come from, guidance, imputation and keyframe warping."""

from sceneadapt.diffusion.config import DiffusionConfig, LossConfig, SamplingConfig
from sceneadapt.diffusion.guidance import Guidance, GuidedDenoiser, check_interval, combine_guidance, interval_timesteps, stack_conditions
from sceneadapt.diffusion.losses import frame_weight, masked_l2, x0_losses
from sceneadapt.diffusion.parameterisation import PARAMETERISATIONS, Parameterisation
from sceneadapt.diffusion.sampler_quality import (
    PAPER_SAMPLING,
    QualityTable,
    SamplingChoice,
    default_sampling,
    read_quality_table,
    resolve_sampling,
)
from sceneadapt.diffusion.samplers import (
    SAMPLERS,
    Imputation,
    KeyframeWarp,
    SampleNoise,
    SamplingOptions,
    StartAnchor,
    check_sampler,
    check_steps,
    ddim_sample_loop,
    dpmpp_2m_sample_loop,
    noise_source,
    p_sample_loop,
    sample_loop,
)
from sceneadapt.diffusion.schedule import SPACINGS, DiffusionSchedule, check_spacing, cosine_alpha_bar, cosine_betas, space_timesteps

__all__ = [
    "PAPER_SAMPLING",
    "PARAMETERISATIONS",
    "SAMPLERS",
    "SPACINGS",
    "DiffusionConfig",
    "DiffusionSchedule",
    "Guidance",
    "GuidedDenoiser",
    "Imputation",
    "KeyframeWarp",
    "LossConfig",
    "Parameterisation",
    "QualityTable",
    "SamplingChoice",
    "SamplingConfig",
    "SampleNoise",
    "SamplingOptions",
    "StartAnchor",
    "combine_guidance",
    "cosine_alpha_bar",
    "cosine_betas",
    "check_sampler",
    "check_spacing",
    "check_steps",
    "default_sampling",
    "check_interval",
    "interval_timesteps",
    "ddim_sample_loop",
    "dpmpp_2m_sample_loop",
    "frame_weight",
    "masked_l2",
    "noise_source",
    "p_sample_loop",
    "read_quality_table",
    "resolve_sampling",
    "sample_loop",
    "space_timesteps",
    "stack_conditions",
    "x0_losses",
]
