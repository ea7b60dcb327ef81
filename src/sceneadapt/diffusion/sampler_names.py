"""The samplers every sampling entry point accepts, and the step counts a run can take.

Every loop of :mod:`sceneadapt.diffusion.samplers` is defined for any respaced run of 1 to T steps (T: the
trained schedule's): one step is a single x̂0 prediction from pure noise. DPM-Solver++(2M) at 1 or 2 steps is
DDIM's deterministic update (its first update has no previous x̂0 to extrapolate from and its final one is
first order by design); its second-order steps begin at the third. The loop runs it, but a user who asks
for DPM-Solver++(2M) by name with fewer steps would get DDIM under its name, so the entry points that take a
sampler from a user (``generate``, the pipeline) ask :func:`check_steps` with the sampler and refuse it.
"""

from __future__ import annotations

from sceneadapt.errors import InputError

SAMPLERS = ("ddim", "ddpm", "dpm++2m")
"""The sampler names every sampling entry point accepts (``--sampler``, recipes)."""


def check_sampler(name: str, where: str = "sampler") -> str:
    """``name`` if it is one of :data:`SAMPLERS`, else :class:`InputError` naming ``where``."""
    if name not in SAMPLERS:
        raise InputError(where, f"must be one of {' | '.join(SAMPLERS)}, got {name!r}")
    return name


MIN_STEPS = {"ddim": 1, "ddpm": 1, "dpm++2m": 3}
"""The fewest steps a sampler asked for by name runs as itself (DPM-Solver++(2M) below 3 is DDIM's update)."""


def check_steps(steps: int, num_timesteps: int | None = None, where: str = "steps", sampler: str | None = None) -> int:
    """``steps`` if it is a whole number >= 1 (>= ``MIN_STEPS[sampler]`` given the ``sampler``) and, given the
    schedule's ``num_timesteps`` T, at most T; else :class:`InputError` naming ``where``."""
    if isinstance(steps, bool) or not isinstance(steps, int):
        raise InputError(where, f"must be a whole number of steps, got {steps!r}")
    if steps < 1:
        raise InputError(where, f"must be at least 1 step, got {steps}")
    if sampler is not None and steps < MIN_STEPS.get(sampler, 1):
        raise InputError(where, f"{sampler} at {steps} step{'s' if steps > 1 else ''} is DDIM's first-order update "
                                f"(its second-order steps begin at step {MIN_STEPS[sampler]}): give at least "
                                f"{MIN_STEPS[sampler]} steps or the ddim sampler")
    if num_timesteps is not None and steps > num_timesteps:
        raise InputError(where, f"{steps} steps is more than the model's schedule has (T = {num_timesteps})")
    return steps
