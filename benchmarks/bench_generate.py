"""Generation overhead and time split, with the tiny random pipeline of the tests (CPU, offline).

Prints medians of: time per image through sq2img (Generator.generate: control conversion, seeding,
metadata) versus a bare diffusers call on the same pipeline and control image (target ratio <= 1.05),
the same for two ControlNets at once (depth + seg, diffusers' MultiControlNetModel, target <= 1.05),
the overhead per denoising step of per-object prompts (``--regions`` described objects of the living
room, masked cross-attention) against the same call without them, and the split of one camera's
work between depth rendering and denoising.

``--full-size`` instead builds the default models' architecture (SD 1.5 UNet, its ControlNet, VAE
and CLIP text encoder) with random weights, so time and peak memory of the real thing can be measured
with no download: weights do not change the compute. It runs through sq2img on ``--device``.

    python benchmarks/bench_generate.py [--size 128] [--steps 4] [--repeats 15] [--threads 1] [--regions 3]
    python benchmarks/bench_generate.py --full-size [--device auto] [--size 512] [--steps 30] [--repeats 3]
        [--regions 3]
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.conftest import (  # noqa: E402  (sets HF_HUB_OFFLINE=1)
    build_tiny_pipeline,
    save_sd_with_controlnet,
    write_char_tokenizer,
)


def timed(function):
    start = time.perf_counter()
    result = function()
    return time.perf_counter() - start, result


def interleaved(first, second, repeats):
    """Seconds of ``repeats`` runs of each, alternating (so load drift affects both alike), after a warm-up."""
    first(), second()
    times = ([], [])
    for _ in range(repeats):
        times[0].append(timed(first)[0])
        times[1].append(timed(second)[0])
    return times


def described_regions(result, count):
    """Per-object prompts for the first ``count`` objects in view of a render (its instance map)."""
    import numpy as np

    from sq2img.generation import RegionalPrompts

    in_view = [index for index in range(1, len(result.instance_ids) + 1) if np.any(result.instances == index)]
    chosen = in_view[:count]
    labels = np.zeros(result.instances.shape, np.uint8)
    for label, index in enumerate(chosen, start=1):
        labels[result.instances == index] = label
    objects = tuple(result.instance_ids[index - 1]["id"] for index in chosen)
    return RegionalPrompts(labels, tuple(f"a beautiful {name}, detailed" for name in objects), objects)


def regional_overhead(generator, control, regions, args, options):
    """Median seconds per image without and with ``regions``, at ``args.steps`` and twice as many steps.

    Two step counts separate the per-image cost (encoding the prompts, building the query map,
    installing the processors) from the per-step cost (the regional cross-attention).
    """
    medians = {}
    for steps in (args.steps, 2 * args.steps):

        def plain(steps=steps):
            generator.generate(control, "a living room", seed=0, steps=steps, **options)

        def regional(steps=steps):
            generator.generate(control, "a living room", seed=0, steps=steps, regions=regions, **options)

        medians[steps] = tuple(statistics.median(times) for times in interleaved(plain, regional, args.repeats))
    return medians


def print_regional(regions, medians, steps):
    (plain, regional), (plain2, regional2) = medians[steps], medians[2 * steps]
    per_step = ((regional2 - plain2) - (regional - plain)) / steps
    per_image = (regional - plain) - steps * per_step
    print(f"per-object prompts ({len(regions.prompts)} objects: {', '.join(regions.objects)}):")
    print(f"  per image at {steps} steps {regional * 1000:8.1f} ms vs {plain * 1000:8.1f} ms without")
    print(f"  at {2 * steps} steps         {regional2 * 1000:8.1f} ms vs {plain2 * 1000:8.1f} ms without")
    step_share = per_step / ((plain2 - plain) / steps)
    print(f"  overhead per step  {per_step * 1000:+8.2f} ms ({step_share:+.1%} of a plain step)")
    print(f"  overhead per image {per_image * 1000:+8.2f} ms (prompt encoding, query map, processors)")


def full_size_cross_attention(regions, repeats):
    """Median seconds of one SD 1.5 cross-attention layer at 512x512 (64x64 latents: 4096 queries,
    320 channels, 8 heads, 768-wide text), plain (77 tokens) and regional (a segment per prompt)."""
    import numpy as np
    import torch
    from diffusers.models.attention_processor import Attention, AttnProcessor2_0
    from PIL import Image

    from sq2img.generation.regional import RegionalAttnProcessor, RegionalPrompts

    torch.manual_seed(0)
    attn = Attention(320, cross_attention_dim=768, heads=8, dim_head=40).eval()
    labels = np.asarray(Image.fromarray(regions.labels).resize((512, 512), Image.Resampling.NEAREST))
    big = RegionalPrompts(labels, regions.prompts, regions.objects)
    processor = RegionalAttnProcessor(big.query_segments(64, 64), 77)
    hidden = torch.randn(2, 4096, 320)
    plain_text, regional_text = torch.randn(2, 77, 768), torch.randn(2, 77 * (1 + len(regions.prompts)), 768)
    with torch.no_grad():
        plain, regional = interleaved(
            lambda: AttnProcessor2_0()(attn, hidden, plain_text),
            lambda: processor(attn, hidden, regional_text),
            repeats,
        )
    return statistics.median(plain), statistics.median(regional)


def two_controlnets(folder, result, args):
    """sq2img vs a bare diffusers multi-ControlNet call: depth + seg (scale 0.6), same pipeline and images."""
    import torch

    from sq2img.generation import condition_images, load_generator

    units = {"depth": folder / "controlnet", "seg": folder / "controlnet_seg"}
    generator = load_generator(folder / "model", units, device="cpu", progress=False)
    controls = condition_images(result, tuple(units))
    size = {"width": args.size, "height": args.size}

    def through_sq2img():
        scales = {"depth": 1.0, "seg": 0.6}
        return generator.generate(controls, "a living room", seed=0, steps=args.steps, controlnet_scale=scales, **size)

    def bare_diffusers():
        return generator.pipeline(
            prompt="a living room",
            image=[controls["depth"], controls["seg"]],
            controlnet_conditioning_scale=[1.0, 0.6],
            num_inference_steps=args.steps,
            guidance_scale=7.5,
            generator=torch.Generator("cpu").manual_seed(0),
            **size,
        ).images[0]

    return interleaved(through_sq2img, bare_diffusers, args.repeats)


def build_full_size_pipeline(root):
    """SD 1.5 + depth ControlNet architecture (configs of the published models), random weights, saved to ``root``."""
    import torch
    from diffusers import AutoencoderKL, ControlNetModel, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    torch.manual_seed(0)
    write_char_tokenizer(root / "vocab")  # token ids only; the text encoder keeps CLIP's full vocabulary size
    cross = ("CrossAttnDownBlock2D",) * 3
    unet = UNet2DConditionModel(
        sample_size=64,
        block_out_channels=(320, 640, 1280, 1280),
        down_block_types=(*cross, "DownBlock2D"),
        up_block_types=("UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
        cross_attention_dim=768,
        attention_head_dim=8,
    )
    vae = AutoencoderKL(
        block_out_channels=(128, 256, 512, 512),
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        layers_per_block=2,
        sample_size=512,
    )
    text_config = CLIPTextConfig(hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12)
    text_encoder, tokenizer = CLIPTextModel(text_config), CLIPTokenizer.from_pretrained(root / "vocab")
    return save_sd_with_controlnet(root, vae, text_encoder, tokenizer, unet, ControlNetModel.from_unet(unet))


def peak_memory_gb(device):
    """Peak GPU memory allocated by torch, or the process's peak resident memory on the CPU, in GB."""
    import resource

    import torch

    if device == "cuda":
        return torch.cuda.max_memory_allocated() / 1e9
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kilobytes on Linux


def full_size(args):
    import multiprocessing

    import numpy as np
    import torch

    from sq2img.generation import load_generator

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        builder = multiprocessing.get_context("spawn").Process(target=build_full_size_pipeline, args=(root,))
        build_seconds, _ = timed(lambda: (builder.start(), builder.join()))  # apart, so peak memory is ours only
        load_seconds, generator = timed(
            lambda: load_generator(root / "model", root / "controlnet", device=args.device, progress=False)
        )
        if generator.device == "cuda":
            torch.cuda.reset_peak_memory_stats()
        control = np.zeros((args.size, args.size, 3), np.uint8)
        control[:, : args.size // 2] = 200

        def one_image():
            generator.generate(control, "a living room", seed=0, steps=args.steps)
            if generator.device == "cuda":
                torch.cuda.synchronize()

        one_image()  # warm-up
        times = [timed(one_image)[0] for _ in range(args.repeats)]
        regional = None
        if args.regions:
            from sq2img.generation import RegionalPrompts

            labels = np.zeros((args.size, args.size), np.uint8)
            for k in range(1, args.regions + 1):  # vertical bands, the left one left to the global prompt
                labels[:, k * args.size // (args.regions + 1) :] = k
            regions = RegionalPrompts(labels, tuple(f"object {k}" for k in range(1, args.regions + 1)))
            regional = (regions, regional_overhead(generator, control, regions, args, {}))
    median, device = statistics.median(times), f"{generator.device} {generator.dtype}"
    memory = "GPU, allocated by torch" if generator.device == "cuda" else "process peak RSS"
    print(f"SD 1.5 + ControlNet architecture, random weights, {device}, torch threads {torch.get_num_threads()}")
    print(f"build {build_seconds:.1f} s, load {load_seconds:.1f} s")
    print(f"per image {args.size}x{args.size}, {args.steps} steps: median {median:.2f} s of {args.repeats} runs")
    print(f"per step {median / args.steps:.2f} s; peak memory {peak_memory_gb(generator.device):.2f} GB ({memory})")
    if regional is not None:
        print_regional(*regional, args.steps)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128, help="image side in pixels (default 128)")
    parser.add_argument("--steps", type=int, default=4, help="denoising steps (default 4)")
    parser.add_argument("--repeats", type=int, default=15, help="timed runs of each variant (default 15)")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (default 1: steadier on a shared CPU)"
    )
    parser.add_argument("--gl", default="raycast", help="render backend for the depth split (default raycast)")
    parser.add_argument(
        "--regions",
        type=int,
        default=None,
        help="described objects for the per-object prompt timing (default 3; 0"
        " with --full-size, where it costs four more images per repeat)",
    )
    parser.add_argument("--full-size", action="store_true", help="the default models' architecture, random weights")
    parser.add_argument("--device", default="auto", help="with --full-size: auto, cuda, mps or cpu")
    args = parser.parse_args()

    import torch

    if args.regions is None:
        args.regions = 0 if args.full_size else 3
    if args.full_size:
        return full_size(args)
    torch.set_num_threads(args.threads)

    from sq2img.generation import load_generator
    from sq2img.render import Renderer
    from sq2img.render.outputs import control_image
    from sq2img.scene import load_scene

    scene = load_scene(ROOT / "examples" / "living_room.sq.json")
    name, camera = next(iter(scene.cameras.items()))
    camera = camera.with_size(args.size, args.size)
    with tempfile.TemporaryDirectory() as folder:
        build_tiny_pipeline(Path(folder))
        load_time, generator = timed(
            lambda: load_generator(Path(folder) / "model", Path(folder) / "controlnet", device="cpu", progress=False)
        )
        with Renderer(backend=args.gl) as renderer:
            renderer.render(scene, camera)  # warm-up: meshes, GL context, kernels
            runs = [timed(lambda: renderer.render(scene, camera, preview=False).depth) for _ in range(args.repeats)]
            render_times, depth = [seconds for seconds, _ in runs], runs[0][1]
        control = control_image(depth)
        options = {"width": args.size, "height": args.size}

        def through_sq2img():
            return generator.generate(control, "a living room", seed=0, steps=args.steps, **options)[0]

        def bare_diffusers():
            from PIL import Image

            return generator.pipeline(
                prompt="a living room",
                image=Image.fromarray(control),
                num_inference_steps=args.steps,
                guidance_scale=7.5,
                generator=torch.Generator("cpu").manual_seed(0),
                **options,
            ).images[0]

        inside_pipeline = []
        draw = generator.draw

        def timed_draw(*call_args):  # the diffusers call inside Generator.generate
            seconds, result = timed(lambda: draw(*call_args))
            inside_pipeline.append(seconds)
            return result

        generator.draw = timed_draw
        sq2img_times, bare_times = interleaved(through_sq2img, bare_diffusers, args.repeats)
        del generator.draw
        with Renderer(backend=args.gl) as renderer:
            result = renderer.render(scene, camera, preview=False)
        regions = described_regions(result, args.regions)

        regional = regional_overhead(generator, control, regions, args, options)
        layer = full_size_cross_attention(regions, args.repeats)
        multi_times, multi_bare_times = two_controlnets(Path(folder), result, args)

    sq2img_median, bare_median = statistics.median(sq2img_times), statistics.median(bare_times)
    own = statistics.median(total - inner for total, inner in zip(sq2img_times, inside_pipeline[1:], strict=True))
    render_median = statistics.median(render_times)
    threads = torch.get_num_threads()
    print(f"tiny pipeline, {args.size}x{args.size}, {args.steps} steps, {args.repeats} runs, torch threads {threads}")
    print(f"load (once per process)        {load_time * 1000:8.1f} ms")
    print(f"per image, sq2img Generator    {sq2img_median * 1000:8.1f} ms")
    print(f"per image, bare diffusers call {bare_median * 1000:8.1f} ms")
    print(f"ratio sq2img / bare            {sq2img_median / bare_median:8.3f}  (target <= 1.05)")
    print(f"ratio of the fastest runs      {min(sq2img_times) / min(bare_times):8.3f}")
    print(f"sq2img's own work per image    {own * 1000:8.1f} ms  (outside the diffusers call)")
    multi, multi_bare = statistics.median(multi_times), statistics.median(multi_bare_times)
    print(f"two ControlNets (depth + seg), per image, sq2img {multi * 1000:8.1f} ms")
    print(f"two ControlNets, bare diffusers multi call     {multi_bare * 1000:8.1f} ms")
    print(f"ratio sq2img / bare, two ControlNets  {multi / multi_bare:8.3f}  (target <= 1.05)")
    print(f"ratio of the fastest runs             {min(multi_times) / min(multi_bare_times):8.3f}")
    print_regional(regions, regional, args.steps)
    print(
        f"  one SD 1.5 cross-attention layer at 512x512: {layer[1] * 1000:.1f} ms regional vs {layer[0] * 1000:.1f} ms"
        f" plain ({layer[1] / layer[0]:.2f}x)"
    )
    print(f"depth render ({renderer.backend:<8}, camera {name}) {render_median * 1000:8.1f} ms")
    share = render_median / (render_median + sq2img_median)
    print(f"split per camera: render {share:.1%}, denoise+decode {1 - share:.1%}")


if __name__ == "__main__":
    main()
