"""Per-object prompts: each described object's prompt acts inside its instance mask only.

Regional prompting by masked cross-attention. The text conditioning is the global prompt's
tokens followed by each region's (one segment each, ``77`` tokens per chunk, every prompt padded to
the longest one's chunks); a custom attention
processor (:class:`RegionalAttnProcessor`) on every cross-attention layer of the UNet and the
ControlNets gives each pixel's query access to one segment only: its region's, or the global
prompt's where no described object is. Attention weights to any other segment are exactly zero:
each segment's queries are attended with that segment's keys alone, so a layer computes as many
attention scores as plain cross-attention (a mask over all segments would compute one set per
segment); gathering each segment's queries makes a layer about 1.1-1.2x a plain one on a CPU
(``benchmarks/bench_generate.py``).
The negative prompt is the same in every segment, so the unconditional branch of classifier-free
guidance is the plain negative prompt.

The region map is a label image, 0 for the global prompt and ``k`` for region ``k``, taken from the
render's instance map (:meth:`RegionalPrompts.from_render`), so the masks follow the objects.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import Sq2imgError
from .prompts import prompt_embeddings

if TYPE_CHECKING:
    from PIL import Image

    from ..scene import Scene

MAX_REGIONS = 254  # labels are stored as uint8, 0 being the global prompt


@dataclass(frozen=True)
class RegionalPrompts:
    """Prompts of image regions.

    Attributes
    ----------
    labels : (H, W) uint8 ndarray
        Per pixel, 0 for the global prompt, ``k`` (1-based) for ``prompts[k - 1]``.
    prompts : tuple of str
        One per region.
    objects : tuple of str
        The object id of each region (for the metadata).
    """

    labels: np.ndarray
    prompts: tuple
    objects: tuple = ()

    @classmethod
    def from_render(cls, scene: Scene, result: Any) -> RegionalPrompts | None:
        """The regions of ``scene``'s objects that have a ``prompt``, from a render's instance map.

        Returns None when no object in view has a prompt.
        """
        described = {obj.id: obj.prompt for obj in scene.objects if getattr(obj, "prompt", None)}
        prompts, objects = [], []
        lookup = np.zeros(len(result.instance_ids) + 1, dtype=np.uint8)
        for index, entry in enumerate(result.instance_ids, start=1):
            if entry["id"] in described and np.any(result.instances == index):
                objects.append(entry["id"])
                prompts.append(described[entry["id"]])
                lookup[index] = len(prompts)
        if not prompts:
            return None
        if len(prompts) > MAX_REGIONS:
            raise Sq2imgError(f"{len(prompts)} described objects in view; at most {MAX_REGIONS} have their own prompt")
        return cls(lookup[result.instances], tuple(prompts), tuple(objects))

    def check(self, width: int, height: int) -> None:
        """Raise :class:`Sq2imgError` unless the label map is ``height`` x ``width`` with a prompt per label."""
        if self.labels.shape != (height, width):
            raise Sq2imgError(
                f"region map is {self.labels.shape[1]}x{self.labels.shape[0]}, the image {width}x{height};"
                " render both from one camera"
            )
        if int(self.labels.max(initial=0)) > len(self.prompts):
            raise Sq2imgError(f"region map has label {int(self.labels.max())} but only {len(self.prompts)} prompts")

    def image(self) -> Image.Image:
        """The label map as a PIL "L" image (what is saved beside generated images)."""
        from PIL import Image

        return Image.fromarray(self.labels)

    def record(self) -> list[dict[str, Any]]:
        """The metadata entry: per region its object, prompt and share of the pixels."""
        return [
            {"object": obj, "prompt": prompt, "fraction": float(np.mean(self.labels == k))}
            for k, (obj, prompt) in enumerate(
                zip(self.objects or [None] * len(self.prompts), self.prompts, strict=True), start=1
            )
        ]

    def query_segments(self, latent_height: int, latent_width: int, device: Any = "cpu") -> dict[int, list[Any]]:
        """Which queries read which prompt, at every UNet resolution.

        Starting at the latent size and halving (rounding up, as the UNet's strided convolutions
        do), each cell takes the label at its centre in the full-size map.

        Returns
        -------
        dict of int to list of (int, LongTensor)
            ``{sequence length: [(segment, query indices), ...]}``: segment 0 is the global
            prompt, ``k`` region ``k``; only segments with queries at that resolution are listed.
        """
        import torch

        height, width = self.labels.shape
        segments, h, w = {}, latent_height, latent_width
        while h * w not in segments:
            rows = ((np.arange(h) + 0.5) * height / h).astype(int)
            cols = ((np.arange(w) + 0.5) * width / w).astype(int)
            labels = self.labels[np.ix_(rows, cols)].reshape(-1)
            segments[h * w] = [
                (int(label), torch.from_numpy(np.flatnonzero(labels == label)).to(device))
                for label in np.unique(labels)
            ]
            h, w = -(-h // 2), -(-w // 2)
        return segments


class RegionalAttnProcessor:
    """Cross-attention where each query attends to its region's prompt tokens only.

    The text tokens are segments of ``tokens`` each (the global prompt's, then each region's);
    the queries of each segment go through diffusers' ``AttnProcessor2_0`` with that segment's
    tokens alone, so a query's attention weights to any other segment's tokens are exactly zero,
    at the cost of plain cross-attention (each query still sees ``tokens`` keys). Self-attention
    is left to the wrapped processor.

    Parameters
    ----------
    segments : dict of int to list of (int, LongTensor)
        From :meth:`RegionalPrompts.query_segments`.
    tokens : int
        Tokens per prompt segment (77 for CLIP).
    """

    def __init__(self, segments: dict[int, list[Any]], tokens: int) -> None:
        from diffusers.models.attention_processor import AttnProcessor2_0

        self.segments = segments
        self.tokens = tokens
        self.inner = AttnProcessor2_0()

    def __call__(
        self,
        attn: Any,
        hidden_states: Any,
        encoder_hidden_states: Any = None,
        attention_mask: Any = None,
        temb: Any = None,
        **kwargs: Any,
    ) -> Any:
        if encoder_hidden_states is None:
            return self.inner(attn, hidden_states, None, attention_mask, temb)
        parts = self.segments.get(hidden_states.shape[1]) if hidden_states.ndim == 3 else None
        if parts is None:
            raise RuntimeError(f"no region map for cross-attention over hidden states {tuple(hidden_states.shape)}")
        tokens = self.tokens
        if len(parts) == 1:  # one prompt at this resolution: all queries at once
            segment = parts[0][0]
            keys = encoder_hidden_states[:, segment * tokens : (segment + 1) * tokens]
            return self.inner(attn, hidden_states, keys, None, temb)
        output = None
        for segment, queries in parts:
            keys = encoder_hidden_states[:, segment * tokens : (segment + 1) * tokens]
            drawn = self.inner(attn, hidden_states[:, queries], keys, None, temb)
            if output is None:
                output = drawn.new_empty(hidden_states.shape[0], hidden_states.shape[1], drawn.shape[-1])
            output[:, queries] = drawn
        return output


def attention_models(pipeline: Any) -> list[Any]:
    """The models whose cross-attention reads the text: the UNet and each ControlNet."""
    controlnet = pipeline.controlnet
    return [pipeline.unet, *getattr(controlnet, "nets", [controlnet])]


@contextmanager
def regional_attention(pipeline: Any, segments: dict[int, list[Any]], tokens: int) -> Iterator[RegionalAttnProcessor]:
    """Within the block, every cross-attention layer (``attn2``) of ``pipeline`` is a :class:`RegionalAttnProcessor`."""
    processor = RegionalAttnProcessor(segments, tokens)
    saved = [(model, model.attn_processors) for model in attention_models(pipeline)]
    try:
        for model, processors in saved:
            model.set_attn_processor(
                {name: processor if name.endswith("attn2.processor") else old for name, old in processors.items()}
            )
        yield processor
    finally:
        for model, processors in saved:
            model.set_attn_processor(processors)


def regional_embeddings(
    pipeline: Any, family: str, prompt: str, negative_prompt: str, regions: RegionalPrompts
) -> tuple[dict[str, Any], int]:
    """Pipeline keyword arguments carrying the global and regional prompts as concatenated embeddings.

    Every prompt is encoded as :func:`sq2img.generation.prompts.prompt_embeddings` does (chunks of
    77 tokens, A1111 weights), all padded to one length ``T``. Returns ``prompt_embeds``
    (1, T * (1 + K), D) and ``negative_prompt_embeds`` (the negative prompt in every segment), plus
    SDXL's pooled embeddings (the global prompt's), in place of ``prompt`` and ``negative_prompt``;
    and ``T``, the tokens per segment.
    """
    texts = [prompt, *regions.prompts]
    encoded, tokens = prompt_embeddings(pipeline, family, texts, negative_prompt)
    positive, negative = encoded["prompt_embeds"], encoded["negative_prompt_embeds"]
    arguments = {
        "prompt_embeds": positive.reshape(1, len(texts) * tokens, -1),
        "negative_prompt_embeds": negative.repeat(1, len(texts), 1),
    }
    if "pooled_prompt_embeds" in encoded:
        arguments["pooled_prompt_embeds"] = encoded["pooled_prompt_embeds"][:1]
        arguments["negative_pooled_prompt_embeds"] = encoded["negative_pooled_prompt_embeds"]
    return arguments, tokens
