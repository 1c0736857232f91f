"""A typed batch of superquadrics in torch: what the network predicts and what LM, growing and pruning refine.

Modelled on pytorch3d's ``Pointclouds``: one object holds the padded tensors of ``B`` objects with
up to ``P`` primitives each, and the operations that keep them consistent (device and dtype moves,
selecting objects, padding and compacting the primitive axis, concatenating batches) live here
once instead of being repeated over dicts of tensors.
"""

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import torch

# Parameters of an unused (padding) primitive: finite and harmless, never active.
_FILL_SCALE, _FILL_EXPONENT = 0.05, 1.0


@dataclass(frozen=True)
class PrimitiveBatch:
    """Superquadrics of ``B`` objects, padded to ``P`` primitives, in the normalised frame.

    Attributes
    ----------
    scale : (B, P, 3) torch.Tensor
        Semi-axes.
    exponents : (B, P, 2) torch.Tensor
        Shape exponents ``e1, e2``.
    rotation : (B, P, 3, 3) torch.Tensor
        Local-to-world rotations.
    translation : (B, P, 3) torch.Tensor
        Centres.
    active : (B, P) bool torch.Tensor
        The primitives that are part of each object's fit (the others are padding).
    existence : (B, P) torch.Tensor
        The network's existence probability (1 for primitives from k-means or growing).
    assignment : (B, N, P) torch.Tensor or None
        Soft point-to-primitive assignment of the points the batch was fitted to, when known.
    """

    scale: torch.Tensor
    exponents: torch.Tensor
    rotation: torch.Tensor
    translation: torch.Tensor
    active: torch.Tensor
    existence: torch.Tensor
    assignment: torch.Tensor | None = None

    @classmethod
    def from_prediction(
        cls, prediction: Mapping[str, torch.Tensor], active: torch.Tensor | None = None
    ) -> "PrimitiveBatch":
        """The batch of a :class:`sq2img.decompose.network.model.SuperDec` output (every query active by default)."""
        exist = prediction["exist"]
        return cls(
            prediction["scale"],
            prediction["exponents"],
            prediction["rotation"],
            prediction["translation"],
            torch.ones_like(exist, dtype=torch.bool) if active is None else active,
            exist,
            prediction.get("assign"),
        )

    @classmethod
    def cat(cls, batches: Sequence["PrimitiveBatch"]) -> "PrimitiveBatch":
        """Concatenate batches along the object axis, padding the primitive axis to the widest."""
        width = max(b.width for b in batches)
        padded = [b.pad(width) for b in batches]
        assigned = all(b.assignment is not None for b in padded)
        values: dict[str, Any] = {}
        for f in fields(cls):
            if f.name == "assignment":
                values[f.name] = (
                    torch.cat([b.assignment for b in padded if b.assignment is not None]) if assigned else None
                )
            else:
                values[f.name] = torch.cat([getattr(b, f.name) for b in padded])
        return cls(**values)

    @property
    def size(self) -> int:
        """Objects in the batch, ``B``."""
        return self.scale.shape[0]

    @property
    def width(self) -> int:
        """Primitive slots per object, ``P``."""
        return self.scale.shape[1]

    @property
    def params(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(scale, exponents, rotation, translation)``."""
        return self.scale, self.exponents, self.rotation, self.translation

    @property
    def counts(self) -> torch.Tensor:
        """Active primitives per object, (B,) long."""
        return self.active.sum(1)

    def replace(self, **changes: Any) -> "PrimitiveBatch":
        """A copy with some fields replaced."""
        return replace(self, **changes)

    def with_params(
        self,
        scale: torch.Tensor,
        exponents: torch.Tensor,
        rotation: torch.Tensor,
        translation: torch.Tensor,
        *,
        active: torch.Tensor | None = None,
    ) -> "PrimitiveBatch":
        """A copy with new parameters (and optionally a new ``active`` mask), the rest kept."""
        changes = dict(scale=scale, exponents=exponents, rotation=rotation, translation=translation)
        if active is not None:
            changes["active"] = active
        return replace(self, **changes)

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "PrimitiveBatch":
        """The batch on ``device``; floating tensors in ``dtype`` when given (``active`` stays bool)."""

        def move(t: torch.Tensor | None) -> torch.Tensor | None:
            if t is None:
                return None
            return t.to(device=device, dtype=dtype if t.is_floating_point() else None)

        moved: dict[str, Any] = {f.name: move(getattr(self, f.name)) for f in fields(self)}
        return replace(self, **moved)

    def rotated(self, rotation: torch.Tensor) -> "PrimitiveBatch":
        """Every object's primitives turned about the origin by its rotation, (B, 3, 3)."""
        rotation = rotation.to(self.rotation)
        return replace(
            self,
            rotation=rotation[:, None] @ self.rotation,
            translation=torch.einsum("bij,bpj->bpi", rotation, self.translation),
        )

    def select(self, rows: torch.Tensor | list[int]) -> "PrimitiveBatch":
        """The objects ``rows`` (an index tensor, a list or a (B,) bool mask) of the batch."""
        picked: dict[str, Any] = {
            f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[rows] for f in fields(self)
        }
        return replace(self, **picked)

    def pad(self, width: int, existence: float = 0.0) -> "PrimitiveBatch":
        """Widen the primitive axis to ``width`` with inactive primitives of existence ``existence``."""
        extra = width - self.width
        if extra <= 0:
            return self
        b = self.size
        eye = torch.eye(3, dtype=self.rotation.dtype, device=self.rotation.device).expand(b, extra, 3, 3)
        assignment = self.assignment
        if assignment is not None:
            assignment = torch.cat([assignment, assignment.new_zeros(b, assignment.shape[1], extra)], 2)
        return PrimitiveBatch(
            torch.cat([self.scale, self.scale.new_full((b, extra, 3), _FILL_SCALE)], 1),
            torch.cat([self.exponents, self.exponents.new_full((b, extra, 2), _FILL_EXPONENT)], 1),
            torch.cat([self.rotation, eye], 1),
            torch.cat([self.translation, self.translation.new_zeros(b, extra, 3)], 1),
            torch.cat([self.active, self.active.new_zeros(b, extra)], 1),
            torch.cat([self.existence, self.existence.new_full((b, extra), existence)], 1),
            assignment,
        )

    def compact(self, active: torch.Tensor | None = None) -> "PrimitiveBatch":
        """Keep the primitives in ``active`` (default ``self.active``), moved to the front; drop
        the columns no object uses."""
        active = self.active if active is None else active
        width = max(1, int(active.sum(1).max())) if active.numel() else 1
        order = torch.argsort((~active).to(torch.int8), dim=1, stable=True)[:, :width]
        rows = torch.arange(self.size, device=active.device)[:, None]
        assignment = self.assignment
        if assignment is not None:
            assignment = torch.gather(assignment, 2, order[:, None, :].expand(-1, assignment.shape[1], -1))
        return PrimitiveBatch(
            self.scale[rows, order],
            self.exponents[rows, order],
            self.rotation[rows, order],
            self.translation[rows, order],
            active[rows, order],
            self.existence[rows, order],
            assignment,
        )

    def where(self, mask: torch.Tensor, other: "PrimitiveBatch") -> "PrimitiveBatch":
        """Per object, ``other``'s primitives where ``mask`` (B,) is True, else this batch's (same width)."""

        def pick(a: torch.Tensor | None, b: torch.Tensor | None) -> torch.Tensor | None:
            if a is None or b is None:
                return None
            return torch.where(mask.reshape(-1, *([1] * (a.dim() - 1))), b.to(a.dtype), a)

        picked: dict[str, Any] = {f.name: pick(getattr(self, f.name), getattr(other, f.name)) for f in fields(self)}
        return replace(self, **picked)


@dataclass(frozen=True)
class Fit:
    """Refined primitives and how well they fit.

    Attributes
    ----------
    primitives : PrimitiveBatch
    chamfer : (B,) torch.Tensor
        L2 Chamfer proxy of the fit (:func:`sq2img.decompose.fit.metrics.chamfer_proxy`).
    start_chamfer : (B,) torch.Tensor or None
        The proxy of the start it was refined from.
    label : (B, N) torch.LongTensor or None
        Final point-to-primitive assignment.
    """

    primitives: PrimitiveBatch
    chamfer: torch.Tensor
    start_chamfer: torch.Tensor | None = None
    label: torch.Tensor | None = None
