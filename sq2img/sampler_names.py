"""Samplers by their A1111 names: the table of names and what each is in diffusers, checked without diffusers.

Names are matched without regard to case; images record the A1111 spelling (``Sampler: DPM++ 2M
Karras`` in the infotext, ``options.sampler`` in the JSON). :mod:`sq2img.generation.samplers`
builds the schedulers; this table is here, below generation, so that options and image records
can be checked without importing it.
"""

import difflib

from .errors import Sq2imgError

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


def sampler_key(name: str | None) -> str:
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


def sampler_name(name: str | None) -> str:
    """The A1111 spelling of a sampler (``"DPM++ 2M Karras"``), what images record."""
    return SAMPLERS[sampler_key(name)][0]
