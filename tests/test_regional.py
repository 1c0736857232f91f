"""Per-object prompts: masked cross-attention gives each region its own text conditioning."""

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from PIL import Image

from sq2img.generation import load_generator
from sq2img.generation.regional import RegionalAttnProcessor, RegionalPrompts, regional_attention

pytestmark = pytest.mark.usefixtures("single_torch_thread")


@pytest.fixture(scope="module")
def generator(tiny_pipeline_dir):
    return load_generator(tiny_pipeline_dir / "model", tiny_pipeline_dir / "controlnet", device="cpu", progress=False)


@pytest.fixture(scope="module")
def regions():
    """64x64: region 1 the left half, region 2 the top right quarter, the global prompt the rest."""
    labels = np.zeros((64, 64), np.uint8)
    labels[:, :32] = 1
    labels[:32, 32:] = 2
    return RegionalPrompts(labels, ("a green velvet sofa", "a brass lamp"), ("sofa", "lamp"))


def _cross_attention(generator):
    """The tiny UNet's first cross-attention layer (at a quarter of the latent size: 4x4 for 64x64 images)."""
    return next(module for name, module in generator.pipeline.unet.named_modules() if name.endswith("attn2"))


TOKENS = 5  # tokens per prompt segment in the layer tests (77 in the pipeline)


def _layer_inputs(attn):
    """Queries of a 4x4 layer (8x8 latents) and keys of three segments (global, region 1, region 2)."""
    generator = torch.Generator().manual_seed(0)
    hidden = torch.randn(2, 16, attn.to_q.in_features, generator=generator)
    text = torch.randn(2, 3 * TOKENS, attn.to_k.in_features, generator=generator)
    return hidden, text


def _segment_of_query(regions):
    rows = cols = ((np.arange(4) + 0.5) * 64 / 4).astype(int)
    return regions.labels[np.ix_(rows, cols)].reshape(-1)


def _masked_attention(attn, hidden, text, segment):
    """Reference: attention over all tokens with weights forced to 0 outside each query's segment; and the weights."""
    allowed = torch.from_numpy(segment)[:, None] == torch.arange(3 * TOKENS)[None, :] // TOKENS
    mask = torch.zeros(allowed.shape).masked_fill(~allowed, float("-inf")).expand(2 * attn.heads, -1, -1)
    query, key = attn.head_to_batch_dim(attn.to_q(hidden)), attn.head_to_batch_dim(attn.to_k(text))
    weights = attn.get_attention_scores(query, key, mask)
    values = torch.bmm(weights, attn.head_to_batch_dim(attn.to_v(text)))
    return attn.to_out[0](attn.batch_to_head_dim(values)), weights


def test_each_query_attends_to_its_own_segment_only(generator, regions):
    attn = _cross_attention(generator)
    hidden, text = _layer_inputs(attn)
    segment = _segment_of_query(regions)
    assert sorted(set(segment)) == [0, 1, 2]
    processor = RegionalAttnProcessor(regions.query_segments(8, 8), TOKENS)
    text.requires_grad_(True)
    output = processor(attn, hidden, text)
    reference, weights = _masked_attention(attn, hidden, text, segment)
    assert torch.allclose(output, reference, atol=1e-5)  # equals attention whose weights elsewhere are 0
    weights = weights.reshape(2, attn.heads, 16, 3, TOKENS)
    for query, own in enumerate(segment):
        others = [s for s in range(3) if s != own]
        assert torch.all(weights[:, :, query, others] == 0)
        (gradient,) = torch.autograd.grad(output[:, query].sum(), text, retain_graph=True)
        by_segment = gradient.reshape(2, 3, TOKENS, -1)
        assert torch.all(by_segment[:, others] == 0)  # other segments' tokens have no influence at all
        assert torch.any(by_segment[:, own] != 0)


def test_each_regions_output_ignores_the_other_regions_tokens(generator, regions):
    attn = _cross_attention(generator)
    hidden, text = _layer_inputs(attn)
    processor = RegionalAttnProcessor(regions.query_segments(8, 8), TOKENS)
    changed = text.clone()
    changed[:, 2 * TOKENS :] = torch.randn(2, TOKENS, text.shape[-1])  # region 2's prompt, replaced
    with torch.no_grad():
        before, after = processor(attn, hidden, text), processor(attn, hidden, changed)
    segment = _segment_of_query(regions)
    assert torch.equal(before[:, segment != 2], after[:, segment != 2])
    assert not torch.allclose(before[:, segment == 2], after[:, segment == 2], atol=1e-3)


def test_regions_prompted_like_the_global_prompt_draw_the_plain_image(generator, regions):
    control = np.zeros((64, 64, 3), np.uint8)
    control[16:48, 16:48] = 180
    (plain,) = generator.generate(control, "a room", seed=2, steps=2)
    same = RegionalPrompts(regions.labels, ("a room", "a room"), regions.objects)
    (regional,) = generator.generate(control, "a room", seed=2, steps=2, regions=same)
    difference = np.abs(np.asarray(plain, np.int16) - np.asarray(regional, np.int16))
    assert difference.max() <= 2  # the same text in every segment: masked attention is plain attention
    (described,) = generator.generate(control, "a room", seed=2, steps=2, regions=regions)
    assert np.abs(np.asarray(plain, np.int16) - np.asarray(described, np.int16)).max() > 10
    record = json.loads(described.info["sq2img"])
    assert [(r["object"], r["prompt"]) for r in record["regions"]] == [
        ("sofa", "a green velvet sofa"),
        ("lamp", "a brass lamp"),
    ]
    assert record["regions"][0]["fraction"] == 0.5
    processors = generator.pipeline.unet.attn_processors
    assert not any(isinstance(p, RegionalAttnProcessor) for p in processors.values())  # restored after the call


def test_processors_cover_unet_and_controlnet_and_are_restored(generator, regions):
    models = [generator.pipeline.unet, generator.pipeline.controlnet]
    with regional_attention(generator.pipeline, regions.query_segments(8, 8), 77):
        for model in models:
            installed = {name: type(p).__name__ for name, p in model.attn_processors.items()}
            assert all(
                (kind == "RegionalAttnProcessor") == name.endswith("attn2.processor")
                for name, kind in installed.items()
            )
            assert "RegionalAttnProcessor" in installed.values()
    for model in models:
        assert "RegionalAttnProcessor" not in {type(p).__name__ for p in model.attn_processors.values()}


def test_regions_come_from_the_instance_map_of_described_objects():
    instances = np.array([[0, 1, 1], [2, 2, 3]], np.uint16)
    result = SimpleNamespace(
        instances=instances,
        instance_ids=[{"id": "sofa", "label": "sofa"}, {"id": "lamp", "label": "lamp"}, {"id": "rug", "label": "rug"}],
    )
    scene = SimpleNamespace(
        objects=[
            SimpleNamespace(id="sofa", prompt="green velvet sofa"),
            SimpleNamespace(id="lamp", prompt=None),
            SimpleNamespace(id="rug", prompt="a red rug"),
            SimpleNamespace(id="hidden", prompt="not in view"),
        ]
    )
    regions = RegionalPrompts.from_render(scene, result)
    assert regions.prompts == ("green velvet sofa", "a red rug") and regions.objects == ("sofa", "rug")
    assert np.array_equal(regions.labels, [[0, 1, 1], [0, 0, 2]])
    scene.objects = [SimpleNamespace(id="sofa", prompt=None)]
    assert RegionalPrompts.from_render(scene, result) is None


def test_regions_are_reproduced_from_the_saved_label_map(generator, regions, tmp_path):
    from sq2img.metadata import read_metadata, save_image
    from sq2img.reproduce import reproduce

    control = np.full((64, 64, 3), 90, np.uint8)
    Image.fromarray(control).save(tmp_path / "v_control.png")
    save_image(regions.image(), tmp_path / "v_regions.png")
    extra = {"control_images": {"depth": "v_control.png"}, "region_map": "v_regions.png"}
    (image,) = generator.generate(control, "a room", seed=6, steps=2, regions=regions, extra_metadata=extra)
    save_image(image, tmp_path / "v.png")
    models = (generator.model, generator.controlnets["depth"])  # local folders are recorded by name
    path, identical = reproduce(tmp_path / "v.png", tmp_path / "again", *models, progress=False)
    assert identical and (tmp_path / "again" / "v_regions.png").is_file()
    assert read_metadata(path)["regions"] == read_metadata(tmp_path / "v.png")["regions"]
    labels = regions.labels.copy()
    labels[0, 0] = 2
    Image.fromarray(labels).save(tmp_path / "v_regions.png")
    with pytest.raises(Exception, match="labels differ"):
        reproduce(tmp_path / "v.png", tmp_path / "third", *models, progress=False)


def test_sdxl_regions(tmp_path, regions):
    from conftest import build_tiny_sdxl_pipeline

    from sq2img.generation import Generator

    root = build_tiny_sdxl_pipeline(tmp_path)
    sdxl = Generator(root / "model", root / "controlnet", device="cpu", progress=False)
    control = np.full((64, 64, 3), 120, np.uint8)
    (plain,) = sdxl.generate(control, "a room", "dark", seed=1, steps=2)
    same = RegionalPrompts(regions.labels, ("a room", "a room"))
    (regional,) = sdxl.generate(control, "a room", "dark", seed=1, steps=2, regions=same)
    assert np.abs(np.asarray(plain, np.int16) - np.asarray(regional, np.int16)).max() <= 2
    (described,) = sdxl.generate(control, "a room", "dark", seed=1, steps=2, regions=regions)
    assert not np.array_equal(np.asarray(described), np.asarray(plain))


# -- through the CLI: objects' prompts from the scene file and the edit language ---------------------
SCENE = Path(__file__).resolve().parent.parent / "examples" / "living_room.sq.json"
CLI = ["--gl", "raycast", "--size", "64x64", "--steps", "2", "--quiet", "--camera", "front"]


def _pixels(path):
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"))


def test_cli_render_applies_an_objects_prompt_inside_its_mask_and_reproduces(tiny_pipeline_args, tmp_path, capsys):
    from sq2img.cli import main
    from sq2img.metadata import read_metadata
    from sq2img.render import Renderer
    from sq2img.scene import load_scene, save_scene

    scene = load_scene(SCENE)
    save_scene(scene.describe("sofa", "a green velvet sofa"), tmp_path / "room.sq.json")
    save_scene(scene, tmp_path / "plain.sq.json")
    for name in ("room", "plain"):
        argv = ["render", str(tmp_path / f"{name}.sq.json"), "-o", str(tmp_path / name), *CLI, *tiny_pipeline_args]
        assert main(argv) == 0
    image = tmp_path / "room" / "room_front_seed1234.png"
    record = read_metadata(image)
    assert [(r["object"], r["prompt"]) for r in record["regions"]] == [("sofa", "a green velvet sofa")]
    labels = np.asarray(Image.open(tmp_path / "room" / record["region_map"]))
    with Renderer("raycast") as renderer:
        result = renderer.render(scene, scene.cameras["front"].with_size(64, 64), preview=False)
    sofa = [entry["id"] for entry in result.instance_ids].index("sofa") + 1
    assert np.array_equal(labels == 1, result.instances == sofa) and labels.max() == 1
    assert "regions" not in read_metadata(tmp_path / "plain" / "plain_front_seed1234.png")
    assert not np.array_equal(_pixels(image), _pixels(tmp_path / "plain" / "plain_front_seed1234.png"))
    assert main(["reproduce", str(image), "-o", str(tmp_path / "again"), "--quiet", *tiny_pipeline_args]) == 0
    assert "identical pixels" in capsys.readouterr().out
    assert np.array_equal(_pixels(tmp_path / "again" / image.name), _pixels(image))


def test_a_moved_object_keeps_its_description_and_lock_redraws_it(tiny_pipeline_args, tmp_path, capsys):
    from sq2img.cli import main
    from sq2img.metadata import read_metadata

    script = tmp_path / "s.sqe"
    script.write_text('describe plant "a flowering cactus"\nrender a\nmove plant by 0.4 0 0\nrender b\n')
    out = tmp_path / "edit"
    assert main(["edit", str(SCENE), str(script), "-o", str(out), *CLI, "--lock", *tiny_pipeline_args]) == 0
    assert any(line.startswith("step 2 'b': locked") for line in capsys.readouterr().out.splitlines())
    first, second = (np.asarray(Image.open(out / f"0{k}_{n}_regions.png")) for k, n in ((1, "a"), (2, "b")))
    assert (first == 1).any() and (second == 1).any() and not np.array_equal(first, second)  # the mask moved along
    record = read_metadata(out / "02_b.png")
    assert record["regions"][0]["object"] == "plant" and record["regions"][0]["prompt"] == "a flowering cactus"
    keep = np.asarray(Image.open(out / "02_b_mask.png")) == 0
    assert not keep[second == 1].any()  # the described object's new place is redrawn
    assert np.array_equal(_pixels(out / "02_b.png")[keep], _pixels(out / "01_a.png")[keep])
