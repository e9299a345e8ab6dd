"""The Stage 2 keypose transformer (paper §3.4, Eqs. 9-14).

One token per mesh vertex of every layer of a character, all layers in one sequence, one
non-autoregressive forward pass per (parameter, keypose). Coordinates are in the shared
frame (``bunraku.rig.model``: the longer canvas side spans [-1, 1], x right, y down);
predicted displacements are in the same frame units.

Token embedding (Eq. 10): ``h = W_v[γ6(v); e_par(p); γ3(q̄); e_lay(i)] + W_a·φ(layer)``.
Blocks: pre-norm ``x += MHA(LN(x)); x += MLP(LN(x))``, MLP ×4, no causal mask, a
key-padding mask so batched characters never see each other, attention through
``scaled_dot_product_attention`` (never materialises the T×T matrix for the joint
model). ``per_layer=True`` adds the block-diagonal constraint of Eq. 11 (a token attends
only to its own layer): the paper's per-layer baseline, identical in every other respect.
Heads (Eqs. 12-13): ``u = tanh(f_dir(H))``, ``s = f_mag(H)``, ``Δv = u·exp(s)``.

Beyond the paper (each ``None`` or ``False``, off, in its configuration): ``class_dim``
adds the layer's taxonomy subclass embedding ``e_cls(c_i)`` to the bracket of Eq. 10.
Our layers always carry a subclass (PSD names, the decomposer, the importer), and with
~20 training characters the network otherwise has to rediscover "this small layer is an
eye" from appearance alone.
``motion_prior`` adds the layer's class-mean prior displacement at this (parameter, key)
(``bunraku.animate.prior.MotionPrior``, fitted on the training characters, divided by
``PRIOR_SCALE``): the network refines the average rig's motion rather than learning it.
The fitted prior travels with the model as ``model.prior`` (a checkpoint's
``prior.json``). ``appearance_dim=None`` drops ``W_a·φ``: measured on our ~20 training
characters, the frozen encoder's features let the network tell training characters apart
and lowered held-out scores (docs/stage2.md). ``group_freqs`` and ``anchor_freqs`` add
where the vertex lies in its part group's box (``group_position``) and in its character's
face and torso boxes (``anchor_position``), computed here from the vertices and classes
the model already gets.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import torch
import torch.nn.functional as F
from torch import nn

from bunraku.rig.taxonomy import SUBCLASS_IDS


def config_field(default, help: str):
    """A config field whose ``help`` travels in its metadata: the training CLI builds its
    options from the fields instead of repeating them."""
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class ModelConfig:
    """Architecture record. The defaults are the paper's sizes (5,145,347 parameters with
    8 parameter ids and 3-layer heads) and the paper's token: every optional input is
    ``None`` (off) in ``ModelConfig()``, and ``None`` is the only way to say "off"
    (``__post_init__`` refuses the old 0 / -1 spellings, which ``bunraku.animate.checkpoint``
    maps when it reads an old record).

    ``layer_slots`` rows of the layer-identity table: layer ``i`` of an ``N``-layer
    character uses row ``i`` when ``N <= layer_slots`` and row ``floor(i*slots/N)``
    otherwise (its relative depth), so any layer count runs on the same weights."""

    vocab_size: int = config_field(8, "rows of the parameter embedding (set from the vocabulary)")
    d_model: int = config_field(256, "model width")
    n_blocks: int = config_field(6, "transformer blocks (0: the coordinate-MLP configuration)")
    n_heads: int = config_field(4, "attention heads")
    mlp_ratio: int = config_field(4, "MLP width over model width in each block")
    pos_freqs: int = config_field(6, "Fourier frequencies of the vertex position (γ6 in Eq. 10)")
    key_freqs: int = config_field(3, "Fourier frequencies of the keypose q̄ (γ3 in Eq. 10)")
    par_dim: int = config_field(64, "width of the parameter embedding e_par")
    lay_dim: int = config_field(64, "width of the layer-identity embedding e_lay")
    layer_slots: int = config_field(28, "rows of the layer-identity table")
    appearance_dim: int | None = config_field(
        384, "width of the frozen encoder's pooled feature φ (384 = DINOv2-small as in the paper; "
        "training takes it from the packs' encoder); none: no W_a·φ term, no encoder runs at inference")
    head_layers: int = config_field(3, "layers of each output head f_dir, f_mag")
    per_layer: bool = config_field(False, "block-diagonal attention of Eq. 11 (the paper's per-layer baseline)")
    class_dim: int | None = config_field(
        None, "width of the layer-subclass embedding e_cls added to each token (none: off, the paper's token)")
    motion_prior: bool = config_field(
        False, "give each token its layer's class-mean prior displacement (bunraku.animate.prior)")
    group_freqs: int | None = config_field(
        None, "give each token γ_M of its position in its part group's box (eyes of one side, mouth, ...; "
        "group_position), M = this (none: off)")
    anchor_freqs: int | None = config_field(
        None, "give each token γ_M of its position in its character's face box and torso box "
        "(anchor_position), M = this (none: off)")

    def __post_init__(self):
        for name, low in (("class_dim", 1), ("appearance_dim", 1), ("group_freqs", 0), ("anchor_freqs", 0)):
            v = getattr(self, name)
            if v is not None and v < low:
                raise ValueError(f"{name} is {v}: at least {low}, or None for off")

    @property
    def appearance(self) -> bool:
        """Whether the token has the ``W_a·φ`` term (an encoder runs at inference)."""
        return self.appearance_dim is not None

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """The config of a record written by ``to_dict`` (records in the older spelling go
        through ``bunraku.animate.checkpoint.upgrade_model_record`` first)."""
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown architecture fields {sorted(unknown)}")
        return cls(**d)


def fourier(x: torch.Tensor, m: int) -> torch.Tensor:
    """γ_m(x) = [x, {sin(2^l π x), cos(2^l π x)}_{l<m}] on the last axis: (..., c) ->
    (..., c(1 + 2m))."""
    freqs = (2.0 ** torch.arange(m, device=x.device, dtype=x.dtype)) * math.pi
    ang = x[..., :, None] * freqs  # (..., c, m)
    return torch.cat([x, torch.sin(ang).flatten(-2), torch.cos(ang).flatten(-2)], dim=-1)


def _group_table() -> tuple[torch.Tensor, int]:
    """Subclass index -> part group index: the class, with the side for paired subclasses
    (eyes/iris_l, eyes/lash_l, eyes/white_l -> eye, left; mouth/lips, mouth/inner ->
    mouth). A brow is a group of its own: inside an eye's box that reached up to the brow,
    where an eyelid lies would depend on how high each artist draws the brow."""
    names = []
    for s in SUBCLASS_IDS:
        cls, sub = s.split("/")
        names.append(("brow" if sub.startswith("brow") else cls) + (sub[-2:] if sub[-2:] in ("_l", "_r") else ""))
    uniq = sorted(set(names))
    return torch.tensor([uniq.index(n) for n in names]), len(uniq)


GROUP_OF_SUBCLASS, N_GROUPS = _group_table()
GROUP_PAD = 0.01  # shared-frame units added to a group box's half extent


def _group_boxes(vertices: torch.Tensor, valid: torch.Tensor, group: torch.Tensor,
                 n_groups: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, n_groups, 2) centre and half extent (+ ``GROUP_PAD``) of the box of the valid
    vertices (B, T, 2) of each group; ``group`` (B, T) long, each token's group index."""
    b, t, _ = vertices.shape
    idx = group[:, :, None].expand(b, t, 2)
    big = torch.finfo(vertices.dtype).max
    lo = torch.full((b, n_groups, 2), big, dtype=vertices.dtype, device=vertices.device)
    hi = torch.full_like(lo, -big)
    lo = lo.scatter_reduce(1, idx, torch.where(valid[:, :, None], vertices, big), "amin")
    hi = hi.scatter_reduce(1, idx, torch.where(valid[:, :, None], vertices, -big), "amax")
    return (lo + hi) / 2, (hi - lo) / 2 + GROUP_PAD


def group_position(vertices: torch.Tensor, valid: torch.Tensor, token_class: torch.Tensor) -> torch.Tensor:
    """(B, T, 2): each vertex's position in the box of all valid vertices of its part
    group (``GROUP_OF_SUBCLASS``) in its character, -1 .. 1 across the box (shared frame
    in, box units out). The upper and the lower eyelid, or lip, are told apart by where
    they lie in the eye or the mouth, which their absolute canvas position cannot say
    across characters."""
    g = GROUP_OF_SUBCLASS.to(vertices.device)[token_class.clamp(min=0)]
    centre, half = _group_boxes(vertices, valid, g, N_GROUPS)
    idx = g[:, :, None].expand(*g.shape, 2)
    rel = (vertices - torch.gather(centre, 1, idx)) / torch.gather(half, 1, idx)
    return torch.where(valid[:, :, None], rel, torch.zeros_like(vertices))


#: Anchors of ``anchor_position``: the face, for the head's motion, and the torso, for
#: the body's (subclass ids), and their ``SUBCLASS_IDS`` indices.
ANCHORS = (("face/skin",), ("torso/body", "torso/garment", "torso/neck"))
_ANCHOR_CLASSES = tuple(torch.tensor([SUBCLASS_IDS.index(i) for i in ids]) for ids in ANCHORS)


def anchor_position(vertices: torch.Tensor, valid: torch.Tensor, token_class: torch.Tensor) -> torch.Tensor:
    """(B, T, 2·len(ANCHORS)): each vertex's position in the box of its character's face
    and in the box of its torso (-1 .. 1 across the box; shared frame in, box units out).
    A character without the anchor's layers uses the box of all its valid vertices. The
    head turns and tilts about the face, the body about the torso; where a vertex lies
    relative to them, not on the canvas, says which way it goes, whatever the framing
    (bust-up or full body, large or chibi)."""
    out = []
    for classes in _ANCHOR_CLASSES:
        member = valid & torch.isin(token_class, classes.to(token_class.device))
        member = torch.where(member.any(1, keepdim=True), member, valid)
        # group 0: the anchor's vertices (the box wanted), group 1: every other token
        centre, half = _group_boxes(vertices, valid, (~member).long(), 2)
        out.append((vertices - centre[:, :1]) / half[:, :1])
    zero = torch.zeros((), dtype=vertices.dtype, device=vertices.device)
    return torch.where(valid[:, :, None], torch.cat(out, -1), zero)


def layer_slot(layer_index: torch.Tensor, n_layers: torch.Tensor, slots: int) -> torch.Tensor:
    """Row of the layer-identity table for layer ``layer_index`` (0 = back) of a character
    with ``n_layers`` layers (both long tensors that broadcast)."""
    n = n_layers.clamp(min=1)
    squeezed = torch.div(layer_index * slots, n, rounding_mode="floor")
    return torch.where(n <= slots, layer_index, squeezed).clamp(0, slots - 1)


class Block(nn.Module):
    def __init__(self, d: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.heads = heads
        self.ln1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, mlp_ratio * d), nn.GELU(), nn.Linear(mlp_ratio * d, d))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        b, t, d = x.shape
        q, k, v = self.qkv(self.ln1(x)).view(b, t, 3, self.heads, d // self.heads).unbind(2)
        a = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), attn_mask=mask
        )
        x = x + self.proj(a.transpose(1, 2).reshape(b, t, d))
        return x + self.mlp(self.ln2(x))


def _head(d: int, out: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers - 1):
        mods += [nn.Linear(d, d), nn.GELU()]
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)


class KeyposeTransformer(nn.Module):
    """F_θ2 of Eq. 9. See the module docstring for the equations."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):  # noqa: B008 (a frozen config)
        super().__init__()
        if cfg.d_model % cfg.n_heads:
            raise ValueError("d_model must be divisible by n_heads")
        self.cfg = cfg
        d = cfg.d_model
        geo = (2 * (1 + 2 * cfg.pos_freqs) + cfg.par_dim + (1 + 2 * cfg.key_freqs) + cfg.lay_dim
               + (cfg.class_dim or 0) + (2 if cfg.motion_prior else 0)
               + (2 * (1 + 2 * cfg.group_freqs) if cfg.group_freqs is not None else 0)
               + (2 * len(ANCHORS) * (1 + 2 * cfg.anchor_freqs) if cfg.anchor_freqs is not None else 0))
        self.e_par = nn.Embedding(cfg.vocab_size, cfg.par_dim)
        self.e_lay = nn.Embedding(cfg.layer_slots, cfg.lay_dim)
        self.e_cls = nn.Embedding(len(SUBCLASS_IDS), cfg.class_dim) if cfg.class_dim is not None else None
        self.prior = None  # a MotionPrior when cfg.motion_prior (not a weight: fitted data)
        self.w_v = nn.Linear(geo, d)
        self.w_a = nn.Linear(cfg.appearance_dim, d) if cfg.appearance_dim is not None else None
        self.blocks = nn.ModuleList(Block(d, cfg.n_heads, cfg.mlp_ratio) for _ in range(cfg.n_blocks))
        self.ln_f = nn.LayerNorm(d)
        self.f_dir = _head(d, 2, cfg.head_layers)
        self.f_mag = _head(d, 1, cfg.head_layers)

    def attention_mask(self, valid: torch.Tensor, token_layer: torch.Tensor) -> torch.Tensor:
        """Boolean SDPA mask (True = may attend). Joint: key padding only, (B, 1, 1, T).
        Per-layer: same layer and real key, (B, 1, T, T); a padding query keeps itself so
        no softmax row is empty."""
        if not self.cfg.per_layer:
            return valid[:, None, None, :]
        same = token_layer[:, :, None] == token_layer[:, None, :]
        allowed = same & valid[:, None, :]
        eye = torch.eye(valid.shape[1], dtype=torch.bool, device=valid.device)
        return (allowed | eye)[:, None]

    def forward(
        self,
        vertices: torch.Tensor,
        token_layer: torch.Tensor,
        valid: torch.Tensor,
        n_layers: torch.Tensor,
        layer_features: torch.Tensor,
        param: torch.Tensor,
        qbar: torch.Tensor,
        layer_class: torch.Tensor | None = None,
        layer_prior: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """vertices (B, T, 2) shared frame; token_layer (B, T) long, the token's layer
        position (0 = back) in its character; valid (B, T) bool, False on padding;
        n_layers (B,) long; layer_features (B, Lmax, A) appearance φ per layer position;
        param (B,) long vocabulary index; qbar (B,) normalised keypose in [-1, 1];
        layer_class (B, Lmax) long index into ``SUBCLASS_IDS`` per layer position (used
        only when ``class_dim`` is set); layer_prior (B, Lmax, 2) the prior displacement per
        layer position divided by ``PRIOR_SCALE`` (used only with ``motion_prior``). Returns u (B, T, 2) in [-1, 1] and s (B, T) log amplitude (frame units)."""
        b, t, _ = vertices.shape
        tl = token_layer.clamp(min=0)
        slot = layer_slot(tl, n_layers[:, None], self.cfg.layer_slots)
        parts = [
            fourier(vertices, self.cfg.pos_freqs),
            self.e_par(param)[:, None, :].expand(b, t, -1),
            fourier(qbar[:, None, None].expand(b, t, 1), self.cfg.key_freqs),
            self.e_lay(slot),
        ]
        if self.e_cls is not None:
            if layer_class is None:
                raise ValueError("this model embeds layer classes: pass layer_class")
            parts.append(self.e_cls(torch.gather(layer_class, 1, tl)))
        if self.cfg.group_freqs is not None:
            if layer_class is None:
                raise ValueError("this model places vertices in their part groups: pass layer_class")
            rel = group_position(vertices, valid, torch.gather(layer_class, 1, tl))
            parts.append(fourier(rel, self.cfg.group_freqs))
        if self.cfg.anchor_freqs is not None:
            if layer_class is None:
                raise ValueError("this model places vertices relative to the face and torso: pass layer_class")
            rel = anchor_position(vertices, valid, torch.gather(layer_class, 1, tl))
            parts.append(fourier(rel, self.cfg.anchor_freqs))
        if self.cfg.motion_prior:
            if layer_prior is None:
                raise ValueError("this model takes a motion prior: pass layer_prior")
            parts.append(torch.gather(layer_prior, 1, tl[:, :, None].expand(b, t, 2)))
        geo = torch.cat(parts, dim=-1)
        h = self.w_v(geo)
        if self.w_a is not None:
            app = torch.gather(layer_features, 1, tl[:, :, None].expand(b, t, layer_features.shape[-1]))
            h = h + self.w_a(app)
        mask = self.attention_mask(valid, token_layer)
        for blk in self.blocks:
            h = blk(h, mask)
        h = self.ln_f(h)
        u = torch.tanh(self.f_dir(h))
        s = self.f_mag(h).squeeze(-1)
        return u, s


def displacement(u: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Eq. 13: Δv = u·exp(s), (B, T, 2) frame units."""
    return u * torch.exp(s)[..., None]


class KeyposeEnsemble(nn.Module):
    """``members`` KeyposeTransformers of one config, trained alike from different seeds
    (``bunraku.train.loop.train_ensemble``); its Δv is the members' mean Δv. ``forward``
    takes the member inputs and returns that mean as (u, s) with ``displacement(u, s)``
    equal to it (s: the log of its larger |component|), so every consumer of one model
    takes an ensemble unchanged. The members share one motion prior (``prior``)."""

    def __init__(self, cfg: ModelConfig, members: int):
        super().__init__()
        if members < 2:
            raise ValueError("an ensemble needs at least 2 members")
        self.cfg = cfg
        self.members = nn.ModuleList(KeyposeTransformer(cfg) for _ in range(members))
        self.prior = None

    def forward(self, *inputs, **kw) -> tuple[torch.Tensor, torch.Tensor]:
        d = torch.stack([displacement(*m(*inputs, **kw)) for m in self.members]).mean(0)
        s = torch.log(d.abs().amax(-1).clamp_min(1e-12))
        return d / torch.exp(s)[..., None], s


#: Floor on a layer's peak amplitude a_i (frame units) before the log in the loss, so a
#: layer the artist leaves still has a finite target; 100× below the metric's moving-vertex
#: gate (``bunraku.animate.data.MOVE_GATE``), so it never marks a scored vertex.
AMPLITUDE_FLOOR = 1e-4


def stage2_loss(
    u: torch.Tensor,
    s: torch.Tensor,
    target: torch.Tensor,
    amplitude: torch.Tensor,
    valid: torch.Tensor,
    rho: float = 0.0,
    lambda_a: float = 1.0,
    balanced: bool = False,
    lambda_d: float = 0.0,
) -> torch.Tensor:
    """Eq. 14. target (B, T, 2) artist Δv; amplitude (B, T) the peak |Δv|_∞ of the
    token's layer at this (p, q) over the layer's full vertex set; valid (B, T).
    L1 on the normalised direction ū = clip(Δv/a, -1, 1) and on log a, masked to real
    tokens, per-layer weight w ∝ a^ρ normalised to unit mean over the real tokens.

    ``balanced`` (ours, not the paper's): a parameter such as an eye blink moves a few
    small layers and leaves most tokens still, so the token mean of Eq. 14 is won by
    predicting "still" everywhere (measured: eye and mouth amplitudes collapsed to the
    floor). Balanced, each sample counts once; its direction term is the mean over the
    tokens of moving layers only (a still layer has no direction to learn) and its
    amplitude term the average of the moving-token and still-token means.

    ``lambda_d`` (ours): adds ``lambda_d`` × the displacement term
    (``displacement_loss``), which scores the predicted Δv = u·exp(s) itself rather than
    its direction and amplitude apart."""
    a = amplitude.clamp(min=AMPLITUDE_FLOOR)
    ubar = (target / a[..., None]).clamp(-1.0, 1.0)
    m = valid.to(u.dtype)
    extra = lambda_d * displacement_loss(u, s, target, a, m) if lambda_d else 0.0
    if balanced:
        return _balanced_loss(u, s, ubar, a, m, lambda_a) + extra
    if rho:
        w = a.pow(rho) * m
        w = w / (w.sum() / m.sum().clamp(min=1))
    else:
        w = m
    n = m.sum().clamp(min=1)
    l_dir = ((u - ubar).abs().sum(-1) * w).sum() / n
    l_mag = ((s - torch.log(a)).abs() * w).sum() / n
    return l_dir + lambda_a * l_mag + extra


#: A layer counts as moving for the balanced loss above ten times the amplitude floor.
MOVING_AMPLITUDE = 10 * AMPLITUDE_FLOOR


def displacement_loss(u, s, target, a, m):
    """The predicted displacement against the artist's, in frame units: per sample the
    L1 error |u·exp(s) - Δv| (x plus y) summed over its real tokens, divided by its
    number of moving-layer tokens and by its largest layer amplitude (so a blink and a
    head turn weigh alike, while within a sample a layer that moves more counts more, as
    it does on screen); the mean over samples that move. ``a`` the floored amplitude,
    ``m`` the real-token mask as a float."""
    pred = displacement(u, s)
    moving = m * (a > MOVING_AMPLITUDE).to(u.dtype)
    scale = (a * moving).amax(-1).clamp(min=MOVING_AMPLITUDE)
    err = ((pred - target).abs().sum(-1) * m).sum(-1) / (moving.sum(-1).clamp(min=1) * scale)
    has = (moving.sum(-1) > 0).to(u.dtype)
    return (err * has).sum() / has.sum().clamp(min=1)


def _balanced_loss(u, s, ubar, a, m, lambda_a):
    """``stage2_loss(balanced=True)``: ubar the clipped normalised target, a the floored
    amplitude, m the real-token mask as a float."""
    moving = m * (a > MOVING_AMPLITUDE).to(u.dtype)
    still = m - moving

    def per_sample_mean(x, w):
        return (x * w).sum(-1) / w.sum(-1).clamp(min=1)

    l_dir = per_sample_mean((u - ubar).abs().sum(-1), moving)
    err = (s - torch.log(a)).abs()
    has_m = (moving.sum(-1) > 0).to(u.dtype)
    has_s = (still.sum(-1) > 0).to(u.dtype)
    l_mag = (per_sample_mean(err, moving) * has_m + per_sample_mean(err, still) * has_s) / (has_m + has_s).clamp(min=1)
    return (l_dir + lambda_a * l_mag).mean()


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
