"""Prompt embeddings as A1111 makes them: prompts of any length, ``(word:1.2)`` weights.

CLIP reads 77 tokens; a longer prompt is cut there (and a style preset's words, which come after
the user's, are what gets cut). Here a prompt is split into chunks of 75 tokens (at the last comma
when one is within the chunk's last 20 tokens, or at ``BREAK``), each encoded as its own 77-token
sequence (BOS, the chunk, EOS, padding) and the chunks' embeddings concatenated; the negative prompt
is padded with empty chunks to the same length (the pipelines need equal shapes). SDXL's pooled
embedding is the first chunk's, as in A1111.

Weights follow A1111's syntax: ``(words)`` multiplies their weight by 1.1, ``[words]`` divides it by
1.1, ``(words:1.5)`` sets it, ``\\(`` is a literal bracket. Each token's embedding is scaled by its
weight and the chunk's mean restored. A prompt without weights that fits in 75 tokens gets exactly
the embeddings diffusers' own ``encode_prompt`` gives it. Nothing is ever evaluated.

>>> parse_weights("a (cosy:1.3) room, [dark]")
[('a ', 1.0), ('cosy', 1.3), (' room, ', 1.0), ('dark', 0.909...)]
"""

import re
from collections.abc import Sequence
from typing import Any

from ..errors import Sq2imgError
from ..limits import MAX_PROMPT_CHUNKS, MAX_PROMPT_NESTING

CHUNK_TOKENS = 75  # each chunk is BOS + 75 tokens + EOS = CLIP's 77 (a tokenizer's model_max_length - 2)
COMMA_BACKTRACK = 20  # a chunk ends at its last comma when that is within its last 20 tokens
MAX_WEIGHT = 100.0
BREAK = "BREAK"

_ATTENTION = re.compile(
    r"""
    \\\( | \\\) | \\\[ | \\] | \\\\ | \\ |   # escaped brackets and backslashes
    \( | \[ |
    :\s*([+-]?[.\d]+)\s*\) |                  # (words:1.2)
    \) | ] |
    [^\\()\[\]:]+ |
    :
    """,
    re.X,
)
_BREAK = re.compile(r"\s*\bBREAK\b\s*", re.S)


def parse_weights(text: str) -> list[tuple[Any, ...]]:
    """The ``(text, weight)`` fragments of a prompt in A1111's weighting syntax (list of tuples).

    Neighbouring fragments of equal weight are merged; ``BREAK`` becomes a ``("BREAK", -1.0)``
    fragment (start a new chunk). Unclosed brackets weigh the rest of the prompt, as in A1111.

    Raises
    ------
    Sq2imgError
        For a weight outside [0, :data:`MAX_WEIGHT`], or brackets nested deeper than
        :data:`sq2img.limits.MAX_PROMPT_NESTING` (which keeps the parse linear in the prompt).
    """
    fragments: list[list[Any]]  # [text, weight], weights scaled in place
    round_open: list[int]
    square_open: list[int]
    fragments, round_open, square_open = [], [], []

    def multiply(start, factor):
        for fragment in fragments[start:]:
            fragment[1] *= factor

    for match in _ATTENTION.finditer(text):
        part, weight = match.group(0), match.group(1)
        if part.startswith("\\") and len(part) > 1:
            fragments.append([part[1:], 1.0])
        elif part in ("(", "[") and len(round_open) + len(square_open) >= MAX_PROMPT_NESTING:
            raise Sq2imgError(
                f"prompt {text[:40]!r}... nests brackets more than {MAX_PROMPT_NESTING} deep;"
                " give a weight instead, e.g. (word:1.5)"
            )
        elif part == "(":
            round_open.append(len(fragments))
        elif part == "[":
            square_open.append(len(fragments))
        elif weight is not None and round_open:
            multiply(round_open.pop(), _weight(weight, text))
        elif part == ")" and round_open:
            multiply(round_open.pop(), 1.1)
        elif part == "]" and square_open:
            multiply(square_open.pop(), 1 / 1.1)
        else:
            for index, piece in enumerate(_BREAK.split(part)):
                if index:
                    fragments.append([BREAK, -1.0])
                fragments.append([piece, 1.0])
    for start in round_open:
        multiply(start, 1.1)
    for start in square_open:
        multiply(start, 1 / 1.1)
    merged: list[list[Any]] = []
    for piece, weight in fragments:
        if merged and merged[-1][1] == weight and weight >= 0:
            merged[-1][0] += piece
        elif piece or weight < 0:
            merged.append([piece, weight])
    return [tuple(fragment) for fragment in merged] or [("", 1.0)]


def _weight(text, prompt):
    try:
        weight = float(text)
    except ValueError:
        weight = float("nan")
    if not 0.0 <= weight <= MAX_WEIGHT:
        raise Sq2imgError(
            f"prompt weight {text!r} in {prompt[:60]!r} must be a number from 0 to {MAX_WEIGHT:g}, e.g. (word:1.2)"
        )
    return weight


def sequence_length(tokenizer: Any) -> int:
    """Tokens per encoded chunk: the tokenizer's ``model_max_length`` (77 for CLIP)."""
    length = tokenizer.model_max_length
    return int(length) if 2 < length <= 1024 else CHUNK_TOKENS + 2


def token_chunks(tokenizer: Any, text: str) -> list[tuple[list[int], list[float]]]:
    """``[(token ids, weights), ...]``: the prompt's tokens (no BOS/EOS) in chunks of at most 75.

    An empty prompt is one empty chunk.
    """
    size = sequence_length(tokenizer) - 2
    fragments = parse_weights(text)
    texts = [piece for piece, weight in fragments if weight >= 0]
    # verbose=False: no "sequence is longer than 77" warning, the chunks are what is encoded
    ids_of = tokenizer(texts, add_special_tokens=False, truncation=False, verbose=False).input_ids if texts else []
    encoded = iter(ids_of)
    comma = tokenizer.get_vocab().get(",</w>")
    ids: list[int]
    weights: list[float]
    chunks, ids, weights = [], [], []

    def close(keep=None):
        keep = len(ids) if keep is None else keep
        chunks.append((ids[:keep], weights[:keep]))
        del ids[:keep], weights[:keep]

    for _, weight in fragments:
        if weight < 0:  # BREAK
            if ids:
                close()
            continue
        for token in next(encoded):
            if len(ids) == size:
                commas = [i for i, t in enumerate(ids) if t == comma] if comma is not None else []
                last = commas[-1] + 1 if commas else None
                close(last if last is not None and size - last <= COMMA_BACKTRACK else None)
            ids.append(token)
            weights.append(float(weight))
    if ids or not chunks:
        close()
    return chunks


def chunk_inputs(tokenizer: Any, chunks: Sequence[tuple[list[int], list[float]]], count: int) -> tuple[Any, Any, Any]:
    """``(ids, weights, mask)`` tensors of shape (count, 77): each chunk as BOS, tokens, EOS, padding.

    Chunks after the given ones are empty (BOS, EOS, padding), what the negative prompt is padded with.
    """
    import torch

    length = sequence_length(tokenizer)
    pad = tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id
    ids = torch.full((count, length), pad, dtype=torch.long)
    weights = torch.ones((count, length), dtype=torch.float32)
    mask = torch.zeros((count, length), dtype=torch.long)
    for row, (tokens, token_weights) in enumerate([*chunks, *[([], [])] * (count - len(chunks))]):
        sequence = [tokenizer.bos_token_id, *tokens, tokenizer.eos_token_id]
        ids[row, : len(sequence)] = torch.tensor(sequence)
        weights[row, 1 : 1 + len(tokens)] = torch.tensor(token_weights)
        mask[row, : len(sequence)] = 1
    return ids, weights, mask


def _encode(text_encoder, ids, mask, penultimate):
    """Hidden states (N, 77, D) of a batch of chunks, and the pooled projection where the encoder has one."""
    import torch
    from diffusers.utils.torch_utils import get_module_execution_device

    device = get_module_execution_device(text_encoder)  # where offloading hooks run it
    use_mask = getattr(text_encoder.config, "use_attention_mask", False)
    with torch.no_grad():
        output = text_encoder(
            ids.to(device), attention_mask=mask.to(device) if use_mask else None, output_hidden_states=penultimate
        )
    hidden = output.hidden_states[-2] if penultimate else output[0]
    pooled = output[0] if output[0].ndim == 2 else None
    return hidden, pooled


def _weighted(hidden, weights):
    """A1111's emphasis: each token's embedding times its weight, then the chunk's mean restored."""
    if bool((weights == 1).all()):
        return hidden  # exactly diffusers' embeddings
    values = hidden.float()
    scaled = values * weights.to(values.device)[..., None]
    ratio = values.mean(dim=(1, 2), keepdim=True) / scaled.mean(dim=(1, 2), keepdim=True)
    return (scaled * ratio).to(hidden.dtype)


def prompt_embeddings(
    pipeline: Any, family: str, prompts: Sequence[str], negative_prompt: str = ""
) -> tuple[dict[str, Any], int]:
    """Pipeline keyword arguments carrying ``prompts`` and ``negative_prompt`` as embeddings.

    Parameters
    ----------
    pipeline : diffusers pipeline
        Its tokenizer(s) and text encoder(s) are used.
    family : {"sd", "sdxl"}
    prompts : list of str
        Encoded in one batch, all padded to the chunk count of the longest (or of the negative).
    negative_prompt : str

    Returns
    -------
    (dict, int)
        ``prompt_embeds`` (len(prompts), T, D) and ``negative_prompt_embeds`` (1, T, D), for SDXL
        also ``pooled_prompt_embeds`` (len(prompts), P) and ``negative_pooled_prompt_embeds``
        (1, P); and ``T``, the tokens per prompt (77 per chunk). An empty negative prompt is zeros
        for an SDXL model whose config says ``force_zeros_for_empty_prompt``, as in diffusers.
    """
    import torch

    texts = [*prompts, negative_prompt or ""]
    if family == "sdxl":
        pairs = [(pipeline.tokenizer, pipeline.text_encoder), (pipeline.tokenizer_2, pipeline.text_encoder_2)]
        pairs = [(tokenizer, encoder) for tokenizer, encoder in pairs if tokenizer is not None]
    else:
        pairs = [(pipeline.tokenizer, pipeline.text_encoder)]
    chunked = [[token_chunks(tokenizer, text) for text in texts] for tokenizer, _ in pairs]
    count = max(len(chunks) for per_encoder in chunked for chunks in per_encoder)
    if count > MAX_PROMPT_CHUNKS:
        longest = max(texts, key=len)
        raise Sq2imgError(
            f"prompt {longest[:40]!r}... is {count} chunks of {CHUNK_TOKENS} tokens, more than the"
            f" {MAX_PROMPT_CHUNKS} sq2img encodes; shorten it"
        )
    hidden_states, pooled = [], None
    for (tokenizer, encoder), per_text in zip(pairs, chunked, strict=True):
        inputs = [chunk_inputs(tokenizer, chunks, count) for chunks in per_text]
        # one encoder pass per text, its chunks as the batch: a one-chunk prompt is then encoded
        # exactly as diffusers does (the batch size can change float results in the last bits)
        encoded = [_encode(encoder, ids, mask, family == "sdxl") for ids, _, mask in inputs]
        weights = torch.cat([weights for _, weights, _ in inputs])
        hidden_states.append(_weighted(torch.cat([hidden for hidden, _ in encoded]), weights))
        if encoded[0][1] is not None:
            pooled = torch.stack([projected[0] for _, projected in encoded])  # each text's first chunk's
    hidden = torch.cat(hidden_states, dim=-1)
    tokens = count * hidden.shape[1]
    hidden = hidden.reshape(len(texts), tokens, hidden.shape[-1])
    positive, negative = hidden[:-1], hidden[-1:]
    arguments = {"prompt_embeds": positive, "negative_prompt_embeds": negative}
    if family == "sdxl":
        negative_pooled = pooled[-1:]  # type: ignore[index]  # SDXL's second encoder always gives pooled
        if not negative_prompt and pipeline.config.get("force_zeros_for_empty_prompt", False):
            negative, negative_pooled = torch.zeros_like(negative), torch.zeros_like(negative_pooled)
        arguments["negative_prompt_embeds"] = negative
        arguments.update(pooled_prompt_embeds=pooled[:-1], negative_pooled_prompt_embeds=negative_pooled)  # type: ignore[index]
    return arguments, tokens
