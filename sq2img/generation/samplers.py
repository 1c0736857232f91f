"""Samplers by their A1111 names, mapped to diffusers schedulers.

A sampler is chosen per call (:meth:`sq2img.generation.Generator.generate`): the scheduler is
built from the pipeline's own scheduler config (its beta schedule, prediction type, timestep
spacing) with the sampler's settings on top, so a model's training choices carry over. Names
are matched without regard to case; images record the A1111 spelling (``Sampler: DPM++ 2M
Karras`` in the infotext, ``options.sampler`` in the JSON).

>>> scheduler_for("dpm++ 2m karras", pipeline.scheduler.config)
DPMSolverMultistepScheduler {...}
"""

from typing import Any

from ..sampler_names import DEFAULT_SAMPLER, SAMPLERS, sampler_key, sampler_name

__all__ = ["DEFAULT_SAMPLER", "SAMPLERS", "sampler_key", "sampler_name", "scheduler_for"]


def scheduler_for(name: str | None, config: Any) -> Any:
    """A new diffusers scheduler for sampler ``name``, from a pipeline's scheduler ``config``.

    Each call gets its own scheduler (multistep schedulers keep state between steps), so calls with
    different samplers on one pipeline do not affect each other.
    """
    import inspect

    import diffusers

    _, class_name, settings = SAMPLERS[sampler_key(name)]
    scheduler_class = getattr(diffusers, class_name)
    accepted = inspect.signature(scheduler_class.__init__).parameters
    # only the settings this scheduler takes: diffusers warns about each other one (another scheduler's)
    shared = {key: value for key, value in dict(config).items() if key in accepted}
    return scheduler_class.from_config({**shared, **settings})  # type: ignore[dict-item]  # SAMPLERS' settings are dicts
