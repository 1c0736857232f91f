"""Write a diffusers SD 1.x or SDXL pipeline folder as one original-format (LDM) ``.safetensors`` file.

The inverse of diffusers' single-file conversion (``convert_ldm_unet_checkpoint``,
``convert_ldm_vae_checkpoint``, ``convert_ldm_clip_checkpoint``, ``convert_open_clip_checkpoint``) for
the UNet, VAE and text encoders, for any block count and ``layers_per_block``: the tests make the kind
of file community checkpoints ship as from the tiny pipelines, then load it back through
``from_single_file``. Test helper only; diffusers has no writer for this format.
"""

import json
from pathlib import Path

RESNET = (  # diffusers -> LDM names inside a UNet resnet
    ("norm1", "in_layers.0"),
    ("conv1", "in_layers.2"),
    ("norm2", "out_layers.0"),
    ("conv2", "out_layers.3"),
    ("time_emb_proj", "emb_layers.1"),
    ("conv_shortcut", "skip_connection"),
)
UNET_LAYERS = {
    "time_embedding.linear_1": "time_embed.0",
    "time_embedding.linear_2": "time_embed.2",
    "conv_in": "input_blocks.0.0",
    "conv_norm_out": "out.0",
    "conv_out": "out.2",
}
VAE_ATTENTION = (
    ("group_norm", "norm"),
    ("to_q", "q"),
    ("to_k", "k"),
    ("to_v", "v"),
    ("to_out.0", "proj_out"),
)


def _renamed(key, pairs):
    for new, old in pairs:
        key = key.replace(f".{new}.", f".{old}.")
    return key


def unet_to_ldm(state, config):
    """A diffusers UNet state dict under LDM names (``model.diffusion_model.`` prefix)."""
    per_block = config["layers_per_block"] + 1  # input blocks per down block (its resnets and the downsampler)
    attention_up = ["CrossAttn" in kind for kind in config.get("up_block_types", ())]
    out = {}
    for key, value in state.items():
        parts = key.split(".")
        head = next((name for name in UNET_LAYERS if key.startswith(name + ".")), None)
        if head is not None:
            ldm = UNET_LAYERS[head] + key[len(head) :]
        elif parts[0] == "down_blocks":
            block, kind, index, rest = int(parts[1]), parts[2], int(parts[3]), ".".join(parts[4:])
            if kind == "downsamplers":  # down_blocks.B.downsamplers.0.conv.* -> input_blocks.N.0.op.*
                ldm = f"input_blocks.{(block + 1) * per_block}.0.op.{rest.removeprefix('conv.')}"
            else:
                slot = "0" if kind == "resnets" else "1"
                ldm = f"input_blocks.{block * per_block + index + 1}.{slot}.{rest}"
        elif parts[0] == "up_blocks":
            block, kind, index, rest = int(parts[1]), parts[2], int(parts[3]), ".".join(parts[4:])
            if kind == "upsamplers":
                slot = 2 if attention_up[block] else 1
                ldm = f"output_blocks.{block * per_block + per_block - 1}.{slot}.{rest}"
            else:
                slot = "0" if kind == "resnets" else "1"
                ldm = f"output_blocks.{block * per_block + index}.{slot}.{rest}"
        elif parts[0] == "mid_block":
            index, rest = int(parts[2]), ".".join(parts[3:])
            ldm = f"middle_block.{2 * index if parts[1] == 'resnets' else 1}.{rest}"
        else:
            raise ValueError(f"no LDM name for UNet key {key}")
        if "resnets" in key:
            ldm = _renamed(ldm, RESNET)
        out[f"model.diffusion_model.{ldm}"] = value
    return out


ADD_EMBEDDING = {"add_embedding.linear_1": "label_emb.0.0", "add_embedding.linear_2": "label_emb.0.2"}


def _unet_state_to_ldm(state, config):
    """:func:`unet_to_ldm` plus SDXL's size/time embedding (``add_embedding`` -> ``label_emb``)."""
    extra = {}
    for key in [key for key in state if key.startswith("add_embedding.")]:
        head, _, leaf = key.rpartition(".")
        extra[f"model.diffusion_model.{ADD_EMBEDDING[head]}.{leaf}"] = state.pop(key)
    return {**unet_to_ldm(state, config), **extra}


def controlnet_to_ldm(state, config, prefix="control_model."):
    """A diffusers ControlNet state dict in lllyasviel's original layout (``zero_convs``, ``input_hint_block``)."""
    hint = {"conv_in": 0, "conv_out": 14}  # diffusers' conversion expects the output conv at index 14
    out, trunk = {}, {}
    for key, value in state.items():
        parts = key.split(".")
        if parts[0] == "controlnet_down_blocks":
            out[f"{prefix}zero_convs.{parts[1]}.0.{parts[2]}"] = value
        elif parts[0] == "controlnet_mid_block":
            out[f"{prefix}middle_block_out.0.{parts[1]}"] = value
        elif parts[0] == "controlnet_cond_embedding":
            index = hint[parts[1]] if parts[1] in hint else 2 * (int(parts[2]) + 1)
            out[f"{prefix}input_hint_block.{index}.{parts[-1]}"] = value
        else:
            trunk[key] = value
    for key, value in unet_to_ldm(trunk, config).items():
        out[prefix + key.removeprefix("model.diffusion_model.")] = value
    return out


def save_ldm_controlnet(controlnet_dir, path):
    """Write the diffusers ControlNet folder ``controlnet_dir`` as one original-layout safetensors file."""
    from safetensors.torch import load_file, save_file

    controlnet_dir = Path(controlnet_dir)
    config = json.loads((controlnet_dir / "config.json").read_text())
    state = controlnet_to_ldm(load_file(controlnet_dir / "diffusion_pytorch_model.safetensors"), config)
    save_file({key: value.contiguous() for key, value in state.items()}, str(path))
    return Path(path)


OPEN_CLIP_LAYER = (  # diffusers -> OpenCLIP names inside one encoder layer
    ("layer_norm1", "ln_1"),
    ("layer_norm2", "ln_2"),
    ("mlp.fc1", "mlp.c_fc"),
    ("mlp.fc2", "mlp.c_proj"),
    ("self_attn.out_proj", "attn.out_proj"),
)


def open_clip_to_ldm(state, prefix):
    """A diffusers ``CLIPTextModelWithProjection`` state dict in OpenCLIP's layout under ``prefix``
    (SDXL's second text encoder): q/k/v fused into ``in_proj``, the projection transposed."""
    import torch

    state = {key.removeprefix("text_model."): value for key, value in state.items()}
    out = {
        f"{prefix}positional_embedding": state.pop("embeddings.position_embedding.weight"),
        f"{prefix}token_embedding.weight": state.pop("embeddings.token_embedding.weight"),
        f"{prefix}ln_final.weight": state.pop("final_layer_norm.weight"),
        f"{prefix}ln_final.bias": state.pop("final_layer_norm.bias"),
        f"{prefix}text_projection": state.pop("text_projection.weight").T.contiguous(),
    }
    state.pop("embeddings.position_ids", None)
    layers = sorted({int(key.split(".")[2]) for key in state if key.startswith("encoder.layers.")})
    for index in layers:
        layer, block = f"encoder.layers.{index}.", f"{prefix}transformer.resblocks.{index}."
        for leaf in ("weight", "bias"):
            parts = [state.pop(f"{layer}self_attn.{name}_proj.{leaf}") for name in "qkv"]
            out[f"{block}attn.in_proj_{leaf}"] = torch.cat(parts)
        for key in [key for key in state if key.startswith(layer)]:
            out[block + _renamed("." + key.removeprefix(layer), OPEN_CLIP_LAYER)[1:]] = state.pop(key)
    if state:
        raise ValueError(f"no OpenCLIP name for {sorted(state)[:3]}")
    return out
    return out


def vae_to_ldm(state, config):
    """A diffusers VAE state dict under LDM names (``first_stage_model.`` prefix); attention as 1x1 convs."""
    blocks = len(config["up_block_types"])
    out = {}
    for key, value in state.items():
        ldm = key.replace("conv_norm_out", "norm_out")
        parts = ldm.split(".")
        if parts[1] == "down_blocks":  # encoder.down_blocks.I.resnets.J / downsamplers.0.conv
            i = parts[2]
            if parts[3] == "resnets":
                ldm = ".".join(["encoder", "down", i, "block", *parts[4:]])
            else:
                ldm = ".".join(["encoder", "down", i, "downsample", *parts[5:]])
        elif parts[1] == "up_blocks":  # decoder up blocks are numbered from the bottom in LDM
            i = str(blocks - 1 - int(parts[2]))
            if parts[3] == "resnets":
                ldm = ".".join(["decoder", "up", i, "block", *parts[4:]])
            else:
                ldm = ".".join(["decoder", "up", i, "upsample", *parts[5:]])
        elif parts[1] == "mid_block":
            if parts[2] == "resnets":
                ldm = ".".join([parts[0], "mid", f"block_{int(parts[3]) + 1}", *parts[4:]])
            else:
                ldm = _renamed("." + ".".join([parts[0], "mid", "attn_1", *parts[4:]]), VAE_ATTENTION)[1:]
                if value.ndim == 2:
                    value = value[:, :, None, None]
        ldm = ldm.replace("conv_shortcut", "nin_shortcut")
        out[f"first_stage_model.{ldm}"] = value
    return out


def save_ldm_checkpoint(model_dir, path):
    """Write the SD 1.x or SDXL pipeline folder ``model_dir`` as one LDM-format safetensors file at ``path``."""
    from safetensors.torch import load_file, save_file

    model_dir = Path(model_dir)
    state = {}
    for part, convert in (("unet", _unet_state_to_ldm), ("vae", vae_to_ldm)):
        config = json.loads((model_dir / part / "config.json").read_text())
        state.update(convert(load_file(model_dir / part / "diffusion_pytorch_model.safetensors"), config))
    xl = (model_dir / "text_encoder_2").is_dir()
    first = "conditioner.embedders.0.transformer." if xl else "cond_stage_model.transformer."
    text = load_file(model_dir / "text_encoder" / "model.safetensors")
    for key, value in text.items():  # transformers >= 5.6 saves CLIPTextModel without the text_model. level
        name = key if key.startswith("text_model.") else f"text_model.{key}"
        state[f"{first}{name}"] = value
    if xl:
        second = load_file(model_dir / "text_encoder_2" / "model.safetensors")
        state.update(open_clip_to_ldm(second, "conditioner.embedders.1.model."))
    save_file({key: value.contiguous() for key, value in state.items()}, str(path))
    return Path(path)
