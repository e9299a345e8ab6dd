"""Instruction-guided re-texturing (``--prompt``) with diffusers' QwenImageEditPlusPipeline,
the Qwen-Image-Edit family the paper used (§4.6).

The weights are a diffusers pipeline folder the user downloaded beforehand (the one with
``model_index.json``); nothing is fetched at run time: loading is ``local_files_only`` and
the Hugging Face hub is switched to offline mode. The editor sees the layer composited on
white at the pipeline's own working size (about one megapixel, aspect kept); its output is
resized back to the layer's exact size and the layer's alpha is restored by the caller
(:func:`bunraku.edit.ops.finish`).
"""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image

from bunraku.errors import UserError

PIPELINE_CLASS = "QwenImageEditPlusPipeline"
# What a transparent texel shows the editor: the paper's layers are edited as drawn on paper.
EDIT_BACKGROUND = (255, 255, 255)


def _torchvision_loads() -> bool:
    try:
        import torchvision  # noqa: F401
    except Exception:  # absent, or a CUDA build that cannot load next to a CPU-only torch
        return False
    return True


@lru_cache(maxsize=1)
def image_only_processor_class():
    """``Qwen2VLProcessor`` without its video processor.

    transformers builds that processor's video half with torchvision, which a CPU-only
    torch often cannot load; image editing never uses it. This subclass takes the same
    tokenizer and image-processor files from the weights' ``processor/`` folder."""
    from transformers import Qwen2VLProcessor
    from transformers.processing_utils import ProcessorMixin

    class ImageOnlyQwen2VLProcessor(Qwen2VLProcessor):
        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            self.image_token = getattr(tokenizer, "image_token", "<|image_pad|>")
            self.video_token = getattr(tokenizer, "video_token", "<|video_pad|>")
            self.image_token_id = tokenizer.convert_tokens_to_ids(self.image_token)
            self.video_token_id = tokenizer.convert_tokens_to_ids(self.video_token)
            ProcessorMixin.__init__(self, image_processor, tokenizer, chat_template=chat_template)

    return ImageOnlyQwen2VLProcessor


def check_weights(weights: str | Path) -> Path:
    """The weights folder, or UserError saying what is wrong with it."""
    root = Path(weights)
    index = root / "model_index.json"
    if not root.is_dir():
        raise UserError(f"--weights {root}: no such folder (download the Qwen-Image-Edit-2509 or later "
                        f"diffusers weights yourself and pass their folder)")
    if not index.is_file():
        raise UserError(f"--weights {root}: not a diffusers pipeline folder (model_index.json is missing)")
    try:
        name = json.loads(index.read_text(encoding="utf-8")).get("_class_name")
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise UserError(f"{index}: invalid JSON ({e})") from None
    if name != PIPELINE_CLASS:
        raise UserError(f"{index}: the pipeline is {name!r}, expected {PIPELINE_CLASS!r} (Qwen-Image-Edit-2509 or later)")
    return root


def load_pipeline(weights: str | Path, device: str | None = None, dtype=None):
    """Load the edit pipeline from a local folder (never from the network).

    device: "cuda" when available, else "cpu". dtype: bfloat16 on CUDA, float32 on CPU."""
    root = check_weights(weights)
    os.environ["HF_HUB_OFFLINE"] = "1"
    try:
        import torch
        from diffusers import QwenImageEditPlusPipeline
    except ImportError as e:
        raise UserError(f"--prompt: the diffusers backend is not installed ({e})") from None
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if dtype is None:
        dtype = torch.bfloat16 if device.startswith("cuda") else torch.float32
    extra = {}
    if not _torchvision_loads():
        extra["processor"] = image_only_processor_class().from_pretrained(root / "processor", local_files_only=True)
    try:
        pipe = QwenImageEditPlusPipeline.from_pretrained(root, local_files_only=True, torch_dtype=dtype, **extra)
    except (OSError, ValueError) as e:
        raise UserError(f"--weights {root}: cannot load the pipeline ({type(e).__name__}: {e})") from None
    return pipe.to(device)


def edit_rgb(pipe, rgba: np.ndarray, prompt: str, seed: int = 0, steps: int | None = None,
             size: tuple[int, int] | None = None) -> np.ndarray:
    """The editor's repaint of one layer as (h, w, 3) uint8, at the layer's size.

    rgba: the layer texture (straight alpha), shown composited on ``EDIT_BACKGROUND``.
    steps: denoising steps (None: the pipeline's default). size: (width, height) of the
    editor's canvas in pixels (None: the pipeline's choice). Seeded: same inputs, same output."""
    import torch

    a = rgba[..., 3:4].astype(np.float32) / 255.0
    shown = rgba[..., :3].astype(np.float32) * a + np.array(EDIT_BACKGROUND, np.float32) * (1.0 - a)
    image = Image.fromarray(np.clip(np.rint(shown), 0, 255).astype(np.uint8))
    kwargs = {} if steps is None else {"num_inference_steps": int(steps)}
    if size is not None:
        kwargs["width"], kwargs["height"] = size
    out = pipe(
        image=[image], prompt=prompt, negative_prompt=" ",
        generator=torch.Generator(device="cpu").manual_seed(int(seed)),
        output_type="np", **kwargs,
    ).images[0]
    rgb = Image.fromarray(np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8))
    h, w = rgba.shape[:2]
    return np.asarray(rgb.resize((w, h), Image.LANCZOS))
