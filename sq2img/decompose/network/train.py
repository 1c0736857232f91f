"""Training of the SuperDec network on procedural objects: self-supervised, optionally supervised by the optimiser.

Run ``python -m sq2img.decompose.network.train --out DIR``. Training resumes from
``DIR/checkpoint.safetensors`` when it exists, logs every term of the loss, and ``--export
FILE.safetensors`` writes the weights that :func:`sq2img.decompose.load_model` reads.
``--minutes`` stops (with a checkpoint) once a wall-clock budget is spent.

With ``--targets DIR`` (shards of :mod:`sq2img.decompose.network.targets`: the full pipeline's fits of
procedural views) every batch is made of those views, exactly rotated and renormalised, and the
loss adds the supervised term of :func:`sq2img.decompose.network.losses.supervised_loss` (Hungarian-matched
primitive parameters, the point-to-primitive assignment, existence) to the paper's losses; new
shards are picked up at every checkpoint, so the targets can be generated while training runs.
``--generator-targets N`` supervises the same way with the procedural generator's own parts of
``N`` objects (exact decompositions, free to compute; partial and noisy views), which is how the
shipped weights were fine-tuned. ``--init-weights`` starts a fresh run from a weights file (e.g.
the shipped ones).
"""

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from tqdm import tqdm

from sq2img.decompose.fit import geometry
from sq2img.decompose.network import data, losses, targets
from sq2img.decompose.network.model import SuperDec
from sq2img.decompose.network.weights_io import load_model, save_weights
from sq2img.io import atomic_path


def _parse(argv):
    parser = argparse.ArgumentParser(
        prog="python -m sq2img.decompose.network.train", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--out", default="/tmp/sq2img_superdec", help="checkpoint and log folder")
    parser.add_argument("--steps", type=int, default=6000, help="total optimisation steps")
    parser.add_argument("--minutes", type=float, default=None, help="stop after this wall-clock budget")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--points", type=int, default=1024, help="points per training view")
    parser.add_argument("--samples", type=int, default=128, help="surface samples per primitive")
    parser.add_argument("--pool", type=int, default=4000, help="procedural objects generated up front")
    parser.add_argument("--lr", type=float, default=6e-4, help="peak learning rate")
    parser.add_argument("--parsimony", default="0.1,0.6", help="parsimony weight before,after --switch")
    parser.add_argument("--switch", type=float, default=0.5, help="fraction of steps where parsimony changes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--checkpoint-every", type=int, default=200)
    parser.add_argument("--log-every", type=int, default=25)
    parser.add_argument("--export", default=None, help="write the weights to this .safetensors file and exit")
    parser.add_argument(
        "--targets", default=None, help="folder of target shards (python -m sq2img.decompose.network.targets)"
    )
    parser.add_argument(
        "--generator-targets",
        type=int,
        default=0,
        help="supervise with the generator's own parts of this many procedural objects (instead of --targets)",
    )
    parser.add_argument("--supervised-weight", type=float, default=1.0, help="weight of the supervised term")
    parser.add_argument("--init-weights", default=None, help="weights (.safetensors) a fresh run starts from")
    return parser.parse_args(argv)


def _learning_rate(progress, peak):
    """Linear warm-up over the first 4% of training, then cosine decay to 5% of the peak.

    ``progress`` in [0, 1] is the larger of the step fraction and the time-budget fraction, so a
    run stopped by ``--minutes`` on a busy machine still ends with a decayed learning rate.
    """
    if progress < 0.04:
        return peak * max(progress, 0.002) / 0.04
    t = min(1.0, (progress - 0.04) / 0.96)
    return peak * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


def _pool(out, count, points, seed):
    """Dense samples of the training objects, cached in ``out`` so a resumed run reuses them."""
    path = out / f"pool_{count}_{points}_{seed}.npz"
    if path.exists():
        cached = np.load(path)
        return cached["points"], cached["normals"]
    pts, nrm, _ = data.make_pool(count, points, seed=seed)
    np.savez(path, points=pts, normals=nrm)
    return pts, nrm


def _generator_pool(out, count, seed):
    """:func:`targets.generator_targets` of ``count`` objects, cached in ``out`` for resumed runs."""
    path = out / f"generator_targets_{count}_{seed}.npz"
    if path.exists():
        return dict(np.load(path))
    print(f"sampling {count} procedural objects with their parts", flush=True)
    pool = targets.generator_targets(count, 2048, seed)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as handle:
            np.savez(handle, **pool)
    return pool


def _batch(pool_points, pool_normals, size, count, rng):
    picks = rng.integers(0, len(pool_points), size=size)
    views = [data.augment(pool_points[k], pool_normals[k], count, rng) for k in picks]
    return torch.as_tensor(np.stack([v[0] for v in views])), torch.as_tensor(np.stack([v[1] for v in views]))


def _save_checkpoint(path, model, optimiser, step, rng, elapsed):
    """Write everything needed to resume as one safetensors file (tensors + JSON metadata, no pickle)."""
    state = optimiser.state_dict()
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    for index, values in state["state"].items():
        for name, value in values.items():
            tensors[f"optimiser.{index}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    metadata = {
        "step": str(step),
        "elapsed": repr(float(elapsed)),
        "rng": json.dumps(rng.bit_generator.state),
        "param_groups": json.dumps(state["param_groups"]),
        "config": json.dumps(model.config),
    }
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)


def _load_checkpoint(path, model, optimiser, rng, device):
    """Restore model, optimiser and data RNG from :func:`_save_checkpoint`; returns (step, elapsed seconds)."""
    with safe_open(str(path), framework="pt", device=str(device)) as handle:
        metadata = handle.metadata()
        tensors = {k: handle.get_tensor(k) for k in handle.keys()}
    model.load_state_dict({k.removeprefix("model."): v for k, v in tensors.items() if k.startswith("model.")})
    optimiser_state = {}
    for key, value in tensors.items():
        if key.startswith("optimiser."):
            _, index, name = key.split(".", 2)
            optimiser_state.setdefault(int(index), {})[name] = value
    optimiser.load_state_dict({"state": optimiser_state, "param_groups": json.loads(metadata["param_groups"])})
    rng.bit_generator.state = json.loads(metadata["rng"])
    return int(metadata["step"]), float(metadata["elapsed"])


def train(args: argparse.Namespace) -> None:
    """Run (or resume) training as configured by the parsed command-line ``args``."""
    if args.targets and args.generator_targets:
        raise SystemExit("--targets and --generator-targets: choose one source of targets")
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.safetensors"
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model = (load_model(args.init_weights) if args.init_weights else SuperDec()).to(args.device)
    optimiser = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    step, elapsed = 0, 0.0
    if ckpt_path.exists():
        step, elapsed = _load_checkpoint(ckpt_path, model, optimiser, rng, args.device)
        print(f"resumed from {ckpt_path} at step {step}", flush=True)
    if args.export:
        if step == 0:
            raise SystemExit(f"--export: no checkpoint in {out} yet (nothing trained): train first")
        meta = {"steps": str(step), "train_seconds": f"{elapsed:.0f}", "config": json.dumps(model.config)}
        save_weights(model, args.export, meta)
        print(f"wrote {args.export} (step {step}, {elapsed / 60:.1f} min)")
        return
    supervision = targets.load_targets(args.targets) if args.targets else None
    if args.targets and supervision is None:
        raise SystemExit(f"--targets {args.targets}: no targets_*.npz shards there")
    if args.generator_targets:
        supervision = _generator_pool(out, args.generator_targets, args.seed + 1000)
    pool_points, pool_normals = (None, None) if supervision else _pool(out, args.pool, 4096, args.seed + 1000)
    directions = geometry.fibonacci_directions(args.samples, device=args.device)
    before, after = (float(x) for x in args.parsimony.split(","))
    log = open(out / "train_log.jsonl", "a")
    start = time.time() - elapsed
    bar = tqdm(total=args.steps, initial=step, desc="train", file=sys.stdout, mininterval=10)
    model.train()
    while step < args.steps:
        progress = step / args.steps
        if args.minutes is not None:
            progress = max(progress, (time.time() - start) / (60 * args.minutes))
        lr = _learning_rate(progress, args.lr)
        for group in optimiser.param_groups:
            group["lr"] = lr
        weight = before if progress < args.switch else after
        if supervision is None:
            points, normals = _batch(pool_points, pool_normals, args.batch, args.points, rng)
            points, normals = points.to(args.device), normals.to(args.device)
            loss, parts = losses.total_loss(model(points), points, directions, normals, parsimony_weight=weight)
        else:
            target = {
                k: v.to(args.device)
                for k, v in targets.augmented_batch(
                    supervision, args.batch, args.points, rng, *((0.3, 0.01) if args.generator_targets else (0, 0))
                ).items()
            }
            prediction = model(target["points"])
            loss, parts = losses.total_loss(prediction, target["points"], directions, None, parsimony_weight=weight)
            supervised, sup_parts = losses.supervised_loss(prediction, target)
            loss = loss + args.supervised_weight * supervised.mean()
            parts.update(sup_parts, views=len(supervision["points"]))
        optimiser.zero_grad(set_to_none=True)
        if torch.isfinite(loss):
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimiser.step()
        step += 1
        bar.update(1)
        if step % args.log_every == 0:
            record = {
                "step": step,
                "loss": loss.item(),
                "lr": lr,
                "parsimony_weight": weight,
                "minutes": (time.time() - start) / 60,
                **parts,
            }
            log.write(json.dumps(record) + "\n")
            log.flush()
            bar.set_postfix(loss=f"{loss.item():.4f}", prims=f"{parts['primitives']:.1f}")
        done = args.minutes is not None and time.time() - start > 60 * args.minutes
        if step % args.checkpoint_every == 0 or step == args.steps or done:
            _save_checkpoint(ckpt_path, model, optimiser, step, rng, time.time() - start)
            if args.targets:  # shards written since the start join the training set
                supervision = targets.load_targets(args.targets)
        if done:
            print(f"time budget reached at step {step}", flush=True)
            break
    bar.close()
    _save_checkpoint(ckpt_path, model, optimiser, step, rng, time.time() - start)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    train(_parse(argv))


if __name__ == "__main__":
    main()
