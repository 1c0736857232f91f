"""A render's progress as the app's page shows it, and its Stop: a tqdm-like bar the generator advances."""

import threading

from ..errors import Sq2imgError


class Stopped(Sq2imgError):
    """A render ended by its page's Stop (or its tab closing) between two denoising steps; nothing saved."""


class RenderProgress:
    """What a render is doing, as the page shows it, and its stop switch: a tqdm-like bar.

    The generator advances it once per denoising step (from diffusers' ``callback_on_step_end``);
    once :meth:`stop` is called the next step raises :class:`Stopped`, which ends the diffusers
    loop within one step.
    """

    def __init__(self) -> None:
        self._stop = threading.Event()
        self.phase = "waiting for another page's render to finish"
        self.steps = 1  # denoising steps per image
        self.images = 1
        self.done = 0  # steps drawn, all images together

    def begin(self, steps: int, images: int) -> None:
        """Drawing starts: ``images`` images of ``steps`` denoising steps each."""
        self.check()
        self.steps, self.images, self.done, self.phase = max(1, steps), max(1, images), 0, "drawing"

    def update(self, n: int = 1) -> None:
        """One more step (the bar's interface); raises :class:`Stopped` once stopped."""
        self.done += n
        self.check()

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        """The bar's label (the generator's "image i/n"): :attr:`text` counts images itself."""

    def close(self) -> None:
        """Nothing to release (the bar's interface)."""

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def check(self) -> None:
        if self._stop.is_set():
            raise Stopped("stopped: no image saved")

    @property
    def text(self) -> str:
        """``image k/n, step N/M`` while drawing, else the phase (waiting, rendering the view)."""
        if self.phase != "drawing":
            return self.phase
        image = min(self.done // self.steps, self.images - 1)
        step = min(self.done - image * self.steps, self.steps)
        return f"image {image + 1}/{self.images}, step {step}/{self.steps}"
