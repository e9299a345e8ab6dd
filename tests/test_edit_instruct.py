"""The instruction-guided backend (QwenImageEditPlusPipeline) on the CPU with tiny,
randomly initialised components, as diffusers tests its own pipelines: built here,
saved as a diffusers weights folder, and loaded back through ``--weights DIR``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bunraku.cli import main
from bunraku.edit import verify_edit
from bunraku.example import example_bundle_path
from bunraku.rig import load

diffusers = pytest.importorskip("diffusers", reason="the diffusers backend is not installed")
torch = pytest.importorskip("torch")

SPECIALS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
            "<|image_pad|>", "<|video_pad|>"]


def _tiny_tokenizer():
    """A byte-level Qwen2 tokenizer with no merges (256 byte tokens + the chat/vision
    special tokens), so no tokenizer files need fetching."""
    from tokenizers.pre_tokenizers import ByteLevel
    from transformers import Qwen2Tokenizer

    vocab = {c: i for i, c in enumerate(sorted(ByteLevel.alphabet()))}
    for s in SPECIALS:
        vocab[s] = len(vocab)
    tok = Qwen2Tokenizer(vocab=vocab, merges=[])
    tok.add_special_tokens({"additional_special_tokens": SPECIALS[1:]})
    return tok, vocab


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory):
    from diffusers import (
        AutoencoderKLQwenImage,
        FlowMatchEulerDiscreteScheduler,
        QwenImageEditPlusPipeline,
        QwenImageTransformer2DModel,
    )
    from transformers import Qwen2_5_VLConfig, Qwen2_5_VLForConditionalGeneration
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    from bunraku.edit.instruct import image_only_processor_class

    tok, vocab = _tiny_tokenizer()
    torch.manual_seed(0)
    transformer = QwenImageTransformer2DModel(
        patch_size=2, in_channels=16, out_channels=4, num_layers=2, attention_head_dim=16,
        num_attention_heads=3, joint_attention_dim=16, guidance_embeds=False, axes_dims_rope=(8, 4, 4))
    torch.manual_seed(0)
    z = 4
    vae = AutoencoderKLQwenImage(base_dim=z * 6, z_dim=z, dim_mult=[1, 2, 4], num_res_blocks=1,
                                 temperal_downsample=[False, True], latents_mean=[0.0] * z, latents_std=[1.0] * z)
    torch.manual_seed(0)
    config = Qwen2_5_VLConfig(
        text_config={"hidden_size": 16, "intermediate_size": 16, "num_hidden_layers": 2, "num_attention_heads": 2,
                     "num_key_value_heads": 2, "vocab_size": len(tok), "rope_theta": 1e6,
                     "rope_scaling": {"mrope_section": [1, 1, 2], "rope_type": "default", "type": "default"}},
        vision_config={"depth": 2, "hidden_size": 16, "intermediate_size": 16, "num_heads": 2, "out_hidden_size": 16},
        hidden_size=16, vocab_size=len(tok),
        vision_start_token_id=vocab["<|vision_start|>"], vision_end_token_id=vocab["<|vision_end|>"],
        vision_token_id=vocab["<|image_pad|>"], image_token_id=vocab["<|image_pad|>"],
        video_token_id=vocab["<|video_pad|>"])
    text_encoder = Qwen2_5_VLForConditionalGeneration(config)
    processor = image_only_processor_class()(image_processor=Qwen2VLImageProcessorPil(), tokenizer=tok)
    pipe = QwenImageEditPlusPipeline(transformer=transformer, vae=vae, scheduler=FlowMatchEulerDiscreteScheduler(),
                                     text_encoder=text_encoder, tokenizer=tok, processor=processor)
    root = tmp_path_factory.mktemp("qwen-edit-tiny")
    pipe.save_pretrained(root)
    # Name the processor as the published weights do, so loading takes the same path.
    index = json.loads((root / "model_index.json").read_text())
    index["processor"] = ["transformers", "Qwen2VLProcessor"]
    (root / "model_index.json").write_text(json.dumps(index))
    return root


@pytest.fixture
def small_canvas(monkeypatch):
    """Shrink the pipeline's working areas (about 1 megapixel) to 32x32 so two denoising
    steps run in seconds on the CPU; the code path is unchanged."""
    from diffusers.pipelines.qwenimage import pipeline_qwenimage_edit_plus as m

    orig = m.calculate_dimensions
    monkeypatch.setattr(m, "calculate_dimensions", lambda area, ratio: orig(min(area, 32 * 32), ratio))


def test_prompt_edit_cli_keeps_rig(tiny_weights, small_canvas, tmp_path, capsys):
    src = example_bundle_path()
    out = tmp_path / "prompt.bunraku"
    args = [str(src), "-o", str(out), "--layer", "iris_l", "--prompt", "make the iris green",
            "--weights", str(tiny_weights), "--steps", "2", "--seed", "3"]
    assert main(["edit", *args]) == 0
    before, after = load(src), load(out)
    i = [l.id for l in before.layers].index("iris_l")
    a, b = before.layers[i].texture, after.layers[i].texture
    assert a.shape == b.shape
    assert np.array_equal(a[..., 3], b[..., 3])
    assert not np.array_equal(a[..., :3], b[..., :3])
    rep = verify_edit(src, out, {"iris_l"})
    assert rep.changed == ["iris_l"]
    assert "1 textures changed" in capsys.readouterr().out
    # Seeded and deterministic: a fresh load of the weights repaints the layer identically.
    from bunraku.edit.instruct import edit_rgb, load_pipeline

    rgb = edit_rgb(load_pipeline(tiny_weights, device="cpu"), a, "make the iris green", seed=3, steps=2)
    assert rgb.shape == a.shape[:2] + (3,) and rgb.dtype == np.uint8
    assert np.array_equal(rgb, b[..., :3])


def test_weights_folder_errors(tmp_path, capsys):
    src = str(example_bundle_path())
    base = ["edit", src, "-o", str(tmp_path / "o.bunraku"), "--layer", "iris_l", "--prompt", "green"]
    assert main([*base, "--weights", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main([*base, "--weights", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "model_index.json is missing" in err and len(err.strip().splitlines()) == 1
    assert main(base) == 2
    assert "--weights" in capsys.readouterr().err
    assert not (tmp_path / "o.bunraku").exists()

