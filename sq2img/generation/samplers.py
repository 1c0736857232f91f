"""Samplers by their A1111 names, mapped to diffusers schedulers.

A sampler is chosen per call (:meth:`sq2img.generation.Generator.generate`): the scheduler is
built from the pipeline's own scheduler config (its beta schedule, prediction type, timestep
spacing) with the sampler's settings on top, so a model's training choices carry over. Names
are matched without regard to case; images record the A1111 spelling (``Sampler: DPM++ 2M
Karras`` in the infotext, ``options.sampler`` in the JSON).

>>> scheduler_for("dpm++ 2m karras", pipeline.scheduler.config)
DPMSolverMultistepScheduler {...}
"""

import difflib

from ..errors import Sq2imgError

# name (lower case, as typed) -> (A1111 spelling, diffusers scheduler class, settings over the base config)
SAMPLERS = {
    "unipc": ("UniPC", "UniPCMultistepScheduler", {}),
    "dpm++ 2m": (
        "DPM++ 2M",
        "DPMSolverMultistepScheduler",
        {"algorithm_type": "dpmsolver++", "solver_order": 2, "use_karras_sigmas": False},
    ),
    "dpm++ 2m karras": (
        "DPM++ 2M Karras",
        "DPMSolverMultistepScheduler",
        {"algorithm_type": "dpmsolver++", "solver_order": 2, "use_karras_sigmas": True},
    ),
    "euler": ("Euler", "EulerDiscreteScheduler", {"use_karras_sigmas": False}),
    "euler a": ("Euler a", "EulerAncestralDiscreteScheduler", {}),
    "ddim": ("DDIM", "DDIMScheduler", {}),
    "lcm": ("LCM", "LCMScheduler", {}),
}
DEFAULT_SAMPLER = "unipc"


def sampler_key(name):
    """The :data:`SAMPLERS` key of ``name`` (any case, A1111 spelling or key; None: the default).

    Raises
    ------
    Sq2imgError
        For an unknown name, with a did-you-mean (naming ```sampler```).
    """
    if name is None:
        return DEFAULT_SAMPLER
    key = " ".join(str(name).lower().replace("_", " ").split())
    if key in SAMPLERS:
        return key
    close = difflib.get_close_matches(key, list(SAMPLERS), n=1, cutoff=0.5)
    hint = f"did you mean {close[0]!r}?" if close else "choose one of"
    raise Sq2imgError(f"`sampler` {str(name)!r} is not one sq2img knows; {hint} ({', '.join(SAMPLERS)})")


def sampler_name(name):
    """The A1111 spelling of a sampler (``"DPM++ 2M Karras"``), what images record."""
    return SAMPLERS[sampler_key(name)][0]


def scheduler_for(name, config):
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
    return scheduler_class.from_config({**shared, **settings})
