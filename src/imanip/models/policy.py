"""The voxel policy: point cloud + proprio + instruction -> keyframe action logits.

:class:`VoxelPolicy` is a plain ``nn.Module`` over tensors;
:class:`VoxelPolicyModule` reads and writes TensorDicts for TorchRL (losses, replay
buffers, environment rollouts).

Growth, for skill-incremental learning (iManip):

* :meth:`VoxelPolicy.add_prompts` gives new skills their action prompts; every
  learned prompt is used for every sample (the sample's skill does not select one).
* :meth:`VoxelPolicy.extend` appends W_Q/W_K columns in the latent self-attention.
* :meth:`VoxelPolicy.add_heads` (beyond the paper) gives new skills a decoder of their own,
  a copy of the shared one, chosen per sample by its instruction; samples of the other
  skills never reach it, so old skills' outputs cannot change through it.
  :meth:`VoxelPolicy.own_growth` makes a stage's new prompts and W_Q/W_K columns private
  to its skills in the same way (only their rows read them).
* :meth:`VoxelPolicy.add_adapters` (beyond the paper, an alternative to heads) gives new
  skills a low-rank update of the frozen layers instead of copies, routed the same way
  (:mod:`imanip.models.adapters`).

All three leave the outputs bit-identical when they happen. They create new parameters:
build the optimiser after them. :meth:`VoxelPolicy.parameter_groups` partitions the
parameters so a stage can freeze what the paper freezes::

    policy.add_prompts(["new_skill"]); policy.extend(8)
    policy.freeze(["encoder", "perceiver", "prompts_old"])  # train prompts, extensions, decoder
    optimiser = torch.optim.Adam(policy.trainable_parameters(), lr=...)

To reload a grown model, rebuild it from its config, ``replay_growth(growth_log)``,
then ``load_state_dict``.
"""

from __future__ import annotations

import contextlib
import copy
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from .adapters import Adapted, Routing, adaptable_layers
from .autocast import autocast_dtype
from .conditioning import pooled_language
from .config import PolicyConfig
from .decoder import ActionDecoder
from .language import (
    ClipLanguageEncoder,
    LanguageEncoder,
    SentenceTransformerLanguageEncoder,
    TokenEmbeddingLanguageEncoder,
)
from .patching import PatchEmbed3d
from .perceiver import ExtendablePerceiverIO
from .proprio_encoder import ProprioEncoder, ProprioStandardizer
from .voxel_encoder import VoxelUNet3D
from .voxelizer import NUM_VOXEL_CHANNELS, Voxelizer

#: what VoxelPolicy.add_heads may copy per skill ("film": the encoder copy conditioned on the
#: instruction, which needs "encoder")
HEAD_PARTS = ("decoder", "encoder", "language", "film")
PARAMETER_GROUPS = ("encoder", "perceiver", "perceiver_extensions", "prompts", "prompts_old", "decoder",
                    "heads", "heads_old", "adapters", "adapters_old")
#: what VoxelPolicy.add_adapters may adapt: the layers under these roots that see one row per
#: sample (the PerceiverIO's input cross-attention reads the shared latents and prompts: left out)
ADAPTER_TARGETS = {"encoder": ("voxel_encoder", "patchify"), "decoder": ("decoder",),
                   "perceiver": ("perceiver.blocks", "perceiver.decoder_attn", "perceiver.lang_proj")}
OUTPUT_KEYS = ("trans", "rot", "grip", "collision", "features")



def build_language_encoder(cfg: PolicyConfig) -> LanguageEncoder:
    if cfg.language == "token_embedding":
        return TokenEmbeddingLanguageEncoder(cfg.lang_dim, cfg.lang_max_length, cfg.lang_vocab_size)
    if cfg.language == "sentence_transformer":
        return SentenceTransformerLanguageEncoder(cfg.sentence_transformer_path, cfg.lang_max_length)
    if cfg.language == "clip":
        return ClipLanguageEncoder(cfg.clip_weights, cfg.clip_model)
    raise ValueError(f"unknown language encoder {cfg.language!r}")


def _instructions_list(instructions, batch: int, key="instructions") -> List[str]:
    if isinstance(instructions, str):
        return [instructions] * batch
    if hasattr(instructions, "tolist") and not isinstance(instructions, (list, tuple)):
        instructions = instructions.tolist()
    try:
        out = list(instructions)
    except TypeError:
        raise ValueError(f"{key}: expected a str or a sequence of str, got {type(instructions).__name__}") from None
    if len(out) == 1 and batch > 1:
        out = out * batch
    if len(out) != batch:
        raise ValueError(f"{key}: expected {batch} instructions (one per sample), got {len(out)}")
    if not all(isinstance(s, str) for s in out):
        raise ValueError(f"{key}: expected strings, got {[type(s).__name__ for s in out][:4]}")
    return out


class VoxelPolicy(nn.Module):
    """PerAct-style keyframe policy with iManip's extendable PerceiverIO.

    Args:
        config: sizes and options (:class:`PolicyConfig`).
        language_encoder: overrides the encoder ``config.language`` names (e.g. a
            stand-in of the same width where CLIP weights are unavailable).
    """

    def __init__(self, config: PolicyConfig, language_encoder: Optional[LanguageEncoder] = None):
        super().__init__()
        cfg = config.validate()
        self.config = cfg
        self.voxelizer = Voxelizer(cfg.scene_bounds, cfg.voxel_size)
        self.voxel_encoder = VoxelUNet3D(NUM_VOXEL_CHANNELS, cfg.unet_channels, cfg.voxel_feat_dim, norm=cfg.conv_norm,
                                         stem_kernel=cfg.stem_kernel, skip_fusion=cfg.skip_fusion)
        self.language_encoder = language_encoder if language_encoder is not None else build_language_encoder(cfg)
        if cfg.encoder_film:
            # after the language encoder, whose width it needs (the order keeps the
            # initialisation of every other part as it was without the option)
            self.voxel_encoder.condition_on_language(self.language_encoder.dim)
        self.proprio_norm = ProprioStandardizer(cfg.proprio_dim)
        self.proprio_encoder = ProprioEncoder(cfg.proprio_dim, cfg.token_dim, cfg.proprio_hidden)
        self.patchify = PatchEmbed3d(cfg.voxel_feat_dim, cfg.token_dim, cfg.patch_size)
        self.perceiver = ExtendablePerceiverIO(
            num_patches=cfg.num_patches,
            token_dim=cfg.token_dim,
            lang_dim=self.language_encoder.dim,
            lang_max_length=self.language_encoder.max_length,
            num_latents=cfg.num_latents,
            latent_dim=cfg.latent_dim,
            depth=cfg.depth,
            latent_heads=cfg.latent_heads,
            latent_dim_head=cfg.latent_dim_head,
            cross_heads=cfg.cross_heads,
            cross_dim_head=cfg.cross_dim_head,
            ff_mult=cfg.ff_mult,
            input_dropout=cfg.input_dropout,
            attn_dropout=cfg.attn_dropout,
            decoder_dropout=cfg.decoder_dropout,
            language_bias=cfg.language_film,
        )
        self.decoder = ActionDecoder(
            voxel_size=cfg.voxel_size,
            patch_size=cfg.patch_size,
            token_dim=cfg.token_dim,
            skip_dim=cfg.voxel_feat_dim,
            up_dim=cfg.decoder_up_dim,
            dim=cfg.decoder_dim,
            hidden=cfg.head_hidden,
            rotation_bins=cfg.rotation_bins,
            offset_head=cfg.offset_head,
            proprio_dim=cfg.proprio_dim if cfg.proprio_to_heads else 0,
            feature_norm=cfg.head_norm,
            conv_norm=cfg.conv_norm,
            local_features=cfg.local_features,
            language_dim=self.language_encoder.dim if cfg.language_film else 0,
            fuse_kernel=cfg.fuse_kernel,
            skip_fusion=cfg.skip_fusion,
        )
        if cfg.channels_last:
            for conv_stack in (self.voxel_encoder, self.patchify, self.decoder):
                conv_stack.to(memory_format=torch.channels_last_3d)
        #: per-skill decoders (add_heads); ``_routes`` maps an instruction to its head
        self.heads = nn.ModuleDict()
        #: per-skill copies of the voxel UNet and patch embedding (add_heads with "encoder")
        self.encoder_heads = nn.ModuleDict()
        self._routes: Dict[str, str] = {}
        self._growth: List[dict] = []
        #: the rows of the batch in flight per skill, for the adapted layers (add_adapters)
        self.routing = Routing()
        #: skills with low-rank adapters (add_adapters)
        self.adapter_skills: List[str] = []

    # -- growth -------------------------------------------------------------------------
    @property
    def skills(self) -> List[str]:
        return self.perceiver.skills

    @property
    def growth_log(self) -> List[dict]:
        return [dict(event) for event in self._growth]

    def add_prompts(self, skill_names: Sequence[str], length: Optional[int] = None) -> List[nn.Parameter]:
        names = [skill_names] if isinstance(skill_names, str) else list(skill_names)
        length = self.config.prompt_length if length is None else int(length)
        new = self.perceiver.add_prompts(names, length)
        self._growth.append({"op": "add_prompts", "skills": names, "length": length})
        return new

    def extend(self, d_new: Optional[int] = None) -> List[nn.Parameter]:
        d_new = self.config.extension_dim if d_new is None else int(d_new)
        new = self.perceiver.extend(d_new)
        self._growth.append({"op": "extend", "d_new": d_new})
        return new

    def add_heads(self, instructions: Mapping[str, Sequence[str]], parts: Sequence[str] = ("decoder",),
                  others: Optional[Mapping[str, Sequence[str]]] = None) -> List[nn.Parameter]:
        """A decoder per skill of ``{skill: its instructions}``, a copy of the shared decoder
        (so outputs stay identical), read by the samples whose instruction is one of the
        skill's. An instruction no head claims goes to the shared decoder. With ``"encoder"``
        in ``parts`` the skill also gets copies of the voxel UNet and the patch embedding, with
        ``"language"`` a copy of the language encoder (its words' embeddings, new words
        included, then train for it alone), so its own features can adapt while the shared
        ones, and every other skill's outputs, stay as they were.

        ``others``: ``{skill: instructions}`` of skills without heads (the base skills): a head
        that claims one of their instructions would take their rows over, so it is refused."""
        parts = tuple(dict.fromkeys(str(p) for p in parts))
        if "decoder" not in parts or not set(parts) <= set(HEAD_PARTS):
            raise ValueError(f"add_heads: parts must include 'decoder' and be among {HEAD_PARTS}, got {parts}")
        if "film" in parts and "encoder" not in parts:
            raise ValueError(f"add_heads: 'film' conditions the skill's encoder copy, so it needs 'encoder', got {parts}")
        if "film" in parts and self.voxel_encoder.film is not None:
            raise ValueError("add_heads: 'film': the shared voxel encoder already reads the instruction "
                             "(encoder_film), so its copy does too; leave 'film' out")
        table = {str(k): [str(t) for t in v] for k, v in dict(instructions).items()}
        known = [k for k in table if k in self.heads]
        if known:
            raise ValueError(f"add_heads: skills already have heads: {known}")
        if self.adapter_skills:
            raise ValueError("add_heads: this policy has adapters; adapters and heads are alternatives")
        self._check_routes(table, others, "add_heads", "head")
        new = []
        for skill, texts in table.items():
            self.heads[skill] = copy.deepcopy(self.decoder)
            self._routes.update({t: skill for t in texts})
            new += list(self.heads[skill].parameters())
            own = {}
            if "encoder" in parts:
                own.update(voxel_encoder=copy.deepcopy(self.voxel_encoder), patchify=copy.deepcopy(self.patchify))
                if "film" in parts:
                    # zero-initialised FiLM layers: the copy's features start as the shared ones'
                    own["voxel_encoder"].condition_on_language(self.language_encoder.dim)
            if "language" in parts:
                own["language_encoder"] = copy.deepcopy(self.language_encoder)
            if own:
                self.encoder_heads[skill] = nn.ModuleDict(own)
                new += list(self.encoder_heads[skill].parameters())
        event = {"op": "add_heads", "instructions": table}
        if parts != ("decoder",):  # growth logs of decoder heads read as they always did
            event["parts"] = list(parts)
        self._growth.append(event)
        return new

    def add_adapters(self, instructions: Mapping[str, Sequence[str]], rank: int = 4, alpha: Optional[float] = None,
                     targets: Sequence[str] = ("encoder", "decoder"),
                     others: Optional[Mapping[str, Sequence[str]]] = None) -> List[nn.Parameter]:
        """A rank-``rank`` update of every adaptable layer under ``targets`` (keys of
        :data:`ADAPTER_TARGETS`) for each skill of ``{skill: its instructions}``, read by the rows
        whose instruction is one of the skill's (:mod:`imanip.models.adapters`); zero at first,
        so outputs stay bit-identical, and never read by another skill's rows. ``alpha``: the
        update's scale is ``alpha / rank`` (default ``alpha = rank``). ``others`` as
        :meth:`add_heads`' (base skills whose instructions no adapter may claim)."""
        targets = tuple(dict.fromkeys(str(t) for t in targets))
        unknown = [t for t in targets if t not in ADAPTER_TARGETS]
        if not targets or unknown:
            raise ValueError(f"add_adapters: targets must be among {sorted(ADAPTER_TARGETS)}, got {list(targets)}")
        if len(self.heads):
            raise ValueError("add_adapters: this policy has skill heads; adapters and heads are alternatives "
                             "(a head's copy would not share the adapters' routing)")
        table = {str(k): [str(t) for t in v] for k, v in dict(instructions).items()}
        self._check_routes(table, others, "add_adapters", "adapters")
        known = [k for k in table if k in self.adapter_skills]
        if known:
            raise ValueError(f"add_adapters: skills already have adapters: {known}")
        alpha = float(rank if alpha is None else alpha)
        layers = []
        for target in targets:
            for root in ADAPTER_TARGETS[target]:
                module = self.get_submodule(root)
                layers += adaptable_layers(module, root)
        if not layers:
            raise ValueError(f"add_adapters: no adaptable layer under {list(targets)}")
        new: List[nn.Parameter] = []
        for parent, attr, _ in layers:
            layer = getattr(parent, attr)
            if not isinstance(layer, Adapted):
                layer = Adapted(layer, self.routing)
                setattr(parent, attr, layer)
            for skill in table:
                new += layer.add(skill, int(rank), alpha)
        for skill, texts in table.items():
            self._routes.update({t: skill for t in texts})
            self.adapter_skills.append(skill)
        self._growth.append({"op": "add_adapters", "instructions": table, "rank": int(rank), "alpha": alpha,
                             "targets": list(targets)})
        return new

    def _check_routes(self, table: Mapping[str, Sequence[str]], others, op: str, parts: str) -> None:
        """Refuse instructions that route elsewhere already or belong to a skill of ``others``
        (``parts``: what the new skills get, for the message)."""
        for skill, texts in table.items():
            if not texts:
                raise ValueError(f"{op}: skill {skill!r} has no instructions to route by")
            taken = [t for t in texts if t in self._routes]
            if taken:
                raise ValueError(f"{op}: instruction {taken[0]!r} of {skill!r} already routes to "
                                 f"{self._routes[taken[0]]!r}")
            for other, used in (others or {}).items():
                shared = sorted(set(texts) & {str(t) for t in used})
                if shared and str(other) != skill:
                    raise ValueError(f"{op}: instruction {shared[0]!r} of the new skill {skill!r} is also one of "
                                     f"{other!r}'s: its {parts} would take {other!r}'s samples over")

    def own_growth(self, skills: Sequence[str], prompts: Sequence[str] = (), extensions: Sequence[int] = ()) -> None:
        """Make growth private to skills that have heads: their ``prompts`` and the extension
        blocks ``extensions`` (indices in the order of :meth:`extend`) are read only by the
        rows routed to them (:meth:`ExtendablePerceiverIO.own`), so an old skill's outputs
        stay bit-identical while those parts learn."""
        skills = [str(s) for s in skills]
        missing = [s for s in skills if s not in self.heads]
        if missing:
            raise ValueError(f"own_growth: skills {missing} have no heads (add_heads first), so no row routes to them")
        prompts, extensions = [str(p) for p in prompts], [int(j) for j in extensions]
        self.perceiver.own(skills, prompts, extensions)
        self._growth.append({"op": "own", "skills": skills, "prompts": prompts, "extensions": extensions})

    def replay_growth(self, log: Iterable[dict]) -> None:
        """Repeat recorded growth on a fresh model (before ``load_state_dict``)."""
        for event in log:
            if event.get("op") == "add_prompts":
                self.add_prompts(event["skills"], event["length"])
            elif event.get("op") == "extend":
                self.extend(event["d_new"])
            elif event.get("op") == "add_heads":
                self.add_heads(event["instructions"], event.get("parts", ("decoder",)))
            elif event.get("op") == "add_adapters":
                self.add_adapters(event["instructions"], event["rank"], event["alpha"], event["targets"])
            elif event.get("op") == "own":
                self.own_growth(event["skills"], event.get("prompts", ()), event.get("extensions", ()))
            else:
                raise ValueError(f"replay_growth: unknown event {event!r}")

    def fit_proprio_stats(self, low_dim: Tensor) -> None:
        """Standardise ``low_dim`` with the statistics of these (N, proprio_dim) samples
        from now on (call once, before the first stage; the stats are saved as buffers)."""
        self.proprio_norm.fit(low_dim)

    # -- parameter groups -----------------------------------------------------------------
    def _latest(self, op: str):
        for event in reversed(self._growth):
            if event["op"] == op:
                return event
        return None

    def parameter_groups(self) -> Dict[str, List[Tuple[str, nn.Parameter]]]:
        """All parameters, each in exactly one group (``PARAMETER_GROUPS``).

        ``encoder``: voxel UNet, language encoder, proprio MLP. ``perceiver``: the
        PerceiverIO (patch embedding, projections, latents, attention blocks, latent
        decoder) including extension columns added before the latest ``extend``.
        ``perceiver_extensions``: the W_Q/W_K columns of the latest ``extend``.
        ``prompts``: prompts and gates of the skills of the latest ``add_prompts``;
        ``prompts_old``: those of earlier calls. ``decoder``: the shared action decoder.
        ``heads``: the decoders (and encoder copies) of the latest ``add_heads``;
        ``heads_old``: earlier ones.
        """
        groups: Dict[str, List[Tuple[str, nn.Parameter]]] = {g: [] for g in PARAMETER_GROUPS}
        latest_prompts = set((self._latest("add_prompts") or {}).get("skills", []))
        latest_heads = set((self._latest("add_heads") or {}).get("instructions", {}))
        latest_adapters = set((self._latest("add_adapters") or {}).get("instructions", {}))
        n_ext = sum(1 for e in self._growth if e["op"] == "extend")
        latest_ext = f".extensions.{n_ext - 1}" if n_ext else None
        for name, param in self.named_parameters():
            root = name.split(".", 1)[0]
            if ".adapters." in name:
                skill = name.split(".adapters.", 1)[1].split(".", 1)[0]
                group = "adapters" if skill in latest_adapters else "adapters_old"
            elif root in ("voxel_encoder", "language_encoder", "proprio_encoder"):
                group = "encoder"
            elif root == "decoder":
                group = "decoder"
            elif root in ("heads", "encoder_heads"):
                group = "heads" if name.split(".", 2)[1] in latest_heads else "heads_old"
            elif name.startswith(("perceiver.prompts.", "perceiver.prompt_gates.")):
                skill = name.split(".", 2)[2]
                group = "prompts" if skill in latest_prompts else "prompts_old"
            elif latest_ext is not None and name.endswith(latest_ext):
                group = "perceiver_extensions"
            elif root in ("perceiver", "patchify"):
                group = "perceiver"
            else:  # a submodule added later: fail loudly rather than mis-freeze it
                raise RuntimeError(f"parameter_groups: parameter {name!r} belongs to no group")
            groups[group].append((name, param))
        return groups

    def freeze(self, groups: Iterable[str], frozen: bool = True) -> None:
        """Set ``requires_grad = not frozen`` for every parameter of the named groups."""
        groups = [groups] if isinstance(groups, str) else list(groups)
        unknown = [g for g in groups if g not in PARAMETER_GROUPS]
        if unknown:
            raise ValueError(f"freeze: unknown groups {unknown}; known: {list(PARAMETER_GROUPS)}")
        table = self.parameter_groups()
        for g in groups:
            for _, param in table[g]:
                param.requires_grad_(not frozen)

    def unfreeze(self, groups: Iterable[str]) -> None:
        self.freeze(groups, frozen=False)

    def trainable_parameters(self) -> List[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    # -- forward ------------------------------------------------------------------------
    def _autocast(self, device: torch.device):
        dtype = autocast_dtype(self.config.autocast, device)
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=device.type, dtype=dtype)

    def forward_grid(self, grid: Tensor, low_dim: Tensor, instructions,
                     target_index: Optional[Tensor] = None) -> Dict[str, Tensor]:
        """A voxel grid (B, 10, V, V, V) -> outputs (see :meth:`forward`)."""
        v = self.config.voxel_size
        if grid.dim() != 5 or grid.shape[1:] != (NUM_VOXEL_CHANNELS, v, v, v):
            raise ValueError(f"VoxelPolicy: grid must be (B, {NUM_VOXEL_CHANNELS}, {v}, {v}, {v}), got {tuple(grid.shape)}")
        b = grid.shape[0]
        if low_dim.shape != (b, self.config.proprio_dim):
            raise ValueError(f"VoxelPolicy: low_dim must be ({b}, {self.config.proprio_dim}), got {tuple(low_dim.shape)}")
        texts = _instructions_list(instructions, b)
        if not self.adapter_skills:
            return self._forward_grid(grid, low_dim, texts, target_index)
        with self.routing.batch(self.route(texts)):
            return self._forward_grid(grid, low_dim, texts, target_index)

    def _forward_grid(self, grid: Tensor, low_dim: Tensor, texts: List[str], target_index) -> Dict[str, Tensor]:
        lang, lang_pad = self._language(texts)
        if self.config.channels_last:
            grid = grid.contiguous(memory_format=torch.channels_last_3d)
        low_dim = self.proprio_norm(low_dim)
        if not self.config.timestep_input:
            low_dim = torch.cat([low_dim[:, :-1], torch.zeros_like(low_dim[:, -1:])], dim=1)
        with self._autocast(grid.device):
            pooled = (pooled_language(lang, lang_pad)
                      if self.config.language_film or self.config.encoder_film or self._film_heads else None)
            feats, tokens = self._encode(texts, grid, pooled)
            proprio = self.proprio_encoder(low_dim)
            language = pooled if self.config.language_film else None
            routes = self.route(texts) if self.heads else None
            out_tokens, _ = self.perceiver(tokens, lang, lang_pad, proprio, pooled=language, routes=routes)
            out = self._decode(texts, out_tokens, feats, low_dim, target_index, language)
        return {k: out[k].float() for k in OUTPUT_KEYS + ("offset",) if k in out}

    @property
    def _film_heads(self) -> bool:
        """Whether an encoder copy of a skill head reads the instruction (``add_heads``' "film")."""
        return any("voxel_encoder" in own and own["voxel_encoder"].film is not None
                   for own in self.encoder_heads.values())

    def route(self, texts: Sequence[str]) -> List[str]:
        """Per instruction, the skill whose own parts (head or adapters) read it ("" for none)."""
        return [self._routes.get(t, "") for t in texts]

    def _language(self, texts) -> Tuple[Tensor, Tensor]:
        """(tokens, pad mask), each row through its skill's language encoder copy or the shared one."""
        lang, pad = self.language_encoder(texts)
        if not len(self.encoder_heads):
            return lang, pad
        names = [n if n in self.encoder_heads and "language_encoder" in self.encoder_heads[n] else ""
                 for n in self.route(texts)]
        for n in sorted(set(names) - {""}):
            lang = _keep_rows(names, n, self.encoder_heads[n]["language_encoder"](texts)[0], lang)
        return lang, pad

    def _encode(self, texts, grid: Tensor, language: Optional[Tensor]) -> Tuple[Tensor, Tensor]:
        """(full-resolution features, patch tokens), each row through its skill's encoder copy
        or the shared one."""
        names = [n if n in self.encoder_heads and "voxel_encoder" in self.encoder_heads[n] else ""
                 for n in self.route(texts)] if len(self.encoder_heads) else []
        if not any(names):
            feats = self.voxel_encoder(grid, _if_conditioned(self.voxel_encoder, language))
            return feats, self.patchify(feats)
        out = None
        # As in _decode: a mixed batch runs every encoder involved on all rows and keeps each
        # one's own rows, so that old rows stay bit-identical to the batch they ran in before.
        for n in sorted(set(names)):
            enc, patchify = ((self.encoder_heads[n]["voxel_encoder"], self.encoder_heads[n]["patchify"]) if n
                             else (self.voxel_encoder, self.patchify))
            feats = enc(grid, _if_conditioned(enc, language))
            part = (feats, patchify(feats))
            out = part if out is None else tuple(_keep_rows(names, n, v, o) for v, o in zip(part, out))
        return out

    def _decode(self, texts, tokens, feats, low_dim, target_index, language) -> Dict[str, Tensor]:
        if not len(self.heads):
            return self.decoder(tokens, feats, low_dim, target_index, language)
        names = self.route(texts)
        decoders = {n: (self.heads[n] if n else self.decoder) for n in set(names)}
        if len(decoders) == 1:
            return next(iter(decoders.values()))(tokens, feats, low_dim, target_index, language)
        # Mixed batch (replay): every head involved decodes the whole batch and keeps its own
        # rows. Decoding row subsets would be cheaper, but a convolution's result depends on
        # the batch it runs in at the last bit, and growth must leave old rows bit-identical.
        out = None
        for n, dec in sorted(decoders.items()):
            part = dec(tokens, feats, low_dim, target_index, language)
            out = dict(part) if out is None else {k: _keep_rows(names, n, v, out[k]) for k, v in part.items()}
        return out

    def forward(
        self,
        points: Tensor,
        colors: Tensor,
        low_dim: Tensor,
        instructions,
        point_mask: Optional[Tensor] = None,
        target_index: Optional[Tensor] = None,
    ) -> Dict[str, Tensor]:
        """Predict one keyframe per sample.

        Args:
            points: (B, N, 3) or (B, H, W, 3) world-frame positions.
            colors: matching (B, N, 3) / (B, H, W, 3), or an image (B, 3, H, W);
                float in [0, 1] or uint8.
            low_dim: (B, proprio_dim).
            instructions: B strings (one string is used for the whole batch).
            point_mask: optional (B, N) or (B, H, W) bool, True for valid points
                (e.g. pixels with depth).
            target_index: optional (B, 3) voxel indices whose local features the heads
                read (``config.local_features``; teacher forcing), else the argmax voxel.

        Returns:
            ``trans`` (B, V, V, V), ``rot`` (B, 3, bins), ``grip`` (B, 2),
            ``collision`` (B, 2) logits and ``features`` (B, head_hidden), float32.
        """
        points, colors, point_mask = flatten_cloud(points, colors, point_mask)
        grid = self.voxelizer(points, colors, point_mask)
        return self.forward_grid(grid, low_dim, instructions, target_index)


def _if_conditioned(encoder, language: Optional[Tensor]) -> Optional[Tensor]:
    """The pooled instruction for an encoder with FiLM layers, None for one without."""
    return language if encoder.film is not None else None


def _keep_rows(names: Sequence[str], name: str, value: Tensor, into: Tensor) -> Tensor:
    """``value`` on the rows routed to ``name`` (``names``: each row's route), ``into`` elsewhere."""
    rows = torch.tensor([m == name for m in names], device=value.device)
    return torch.where(rows.reshape(-1, *([1] * (value.dim() - 1))), value, into)


def flatten_cloud(points: Tensor, colors: Tensor, mask: Optional[Tensor] = None, names=("points", "colors", "point_mask")):
    """Accept (B, N, 3) or (B, H, W, 3) clouds with per-point or image-layout colours."""
    pn, cn, mn = names
    if points.dim() not in (3, 4) or points.shape[-1] != 3:
        raise ValueError(f"{pn}: expected (B, N, 3) or (B, H, W, 3), got {tuple(points.shape)}")
    b = points.shape[0]
    if colors.shape != points.shape:
        image_layout = points.dim() == 4 and colors.shape == (b, 3, *points.shape[1:3])
        if not image_layout:
            raise ValueError(
                f"{cn}: expected {tuple(points.shape)} (or (B, 3, H, W) for an image), got {tuple(colors.shape)}"
            )
        colors = colors.permute(0, 2, 3, 1)
    if mask is not None:
        if mask.shape != points.shape[:-1]:
            raise ValueError(f"{mn}: expected {tuple(points.shape[:-1])}, got {tuple(mask.shape)}")
        mask = mask.reshape(b, -1)
    return points.reshape(b, -1, 3), colors.reshape(b, -1, 3), mask


#: where a caller names the voxel whose local features the heads read (see VoxelPolicyModule)
HEAD_TARGET_KEY = ("head_target", "trans_idx")


class VoxelPolicyModule(TensorDictModuleBase):
    """:class:`VoxelPolicy` over TensorDicts.

    Reads (key names configurable):

    * ``("obs", "points")`` (B, N, 3) or (B, H, W, 3) world-frame points;
    * ``("obs", "colors")`` matching, or an image (B, 3, H, W); float [0, 1] or uint8;
    * ``("obs", "low_dim")`` (B, proprio_dim);
    * ``"instruction"``: one str per sample (a list, ``NonTensorStack`` or one
      ``NonTensorData`` for the whole batch);
    * optional ``("obs", "point_mask")`` bool, True for valid points;
    * optional :data:`HEAD_TARGET_KEY` (B, 3) voxel indices: with ``local_features`` the
      rotation, gripper and collision heads read the features there instead of at the
      heatmap's argmax, in any mode (ranking alternative keyframes at evaluation). In
      training mode the target voxel ``teacher_key`` (``("action", "trans_idx")``, the
      action loss's ``trans_idx`` key, which its ``set_keys`` keeps in step) plays that
      role (teacher forcing).

    ``"skill"`` is not read: a sample's instruction picks its head, and with it the prompts
    and W_Q/W_K columns its skill owns (:meth:`VoxelPolicy.own_growth`); every other
    learned prompt is used for every sample.

    Writes ``("q", "trans")`` (B, V, V, V), ``("q", "rot")`` (B, 3, 72),
    ``("q", "grip")`` (B, 2), ``("q", "collision")`` (B, 2) logits, with an offset head
    ``("q", "offset")`` (B, 3, V, V, V), and ``"features"`` (B, head_hidden). A TensorDict without a batch dimension (one environment step) is
    handled as a batch of one, and its outputs are written without one.
    """

    def __init__(
        self,
        policy: VoxelPolicy,
        *,
        points_key=("obs", "points"),
        colors_key=("obs", "colors"),
        low_dim_key=("obs", "low_dim"),
        instruction_key="instruction",
        point_mask_key=("obs", "point_mask"),
        out_prefix="q",
        features_key="features",
        teacher_key=("action", "trans_idx"),
    ):
        super().__init__()
        self.policy = policy
        self.teacher_key = teacher_key
        self.points_key, self.colors_key, self.low_dim_key = points_key, colors_key, low_dim_key
        self.instruction_key, self.point_mask_key = instruction_key, point_mask_key
        self.in_keys = [points_key, colors_key, low_dim_key, instruction_key]
        heads = ("trans", "rot", "grip", "collision") + (("offset",) if policy.config.offset_head else ())
        self.q_keys = {k: (out_prefix, k) for k in heads}
        self.features_key = features_key
        self.out_keys = [*self.q_keys.values(), features_key]
        # Set with object.__setattr__: a wrapper (DDP) is not a submodule, so the state
        # dict keeps its keys whether or not training runs distributed.
        object.__setattr__(self, "_runner", None)

    @contextlib.contextmanager
    def running_through(self, wrapper):
        """Inside the block, forward passes go through ``wrapper`` (``DistributedDataParallel``
        around ``self.policy``), which must take and return what the policy does."""
        object.__setattr__(self, "_runner", wrapper)
        try:
            yield self
        finally:
            object.__setattr__(self, "_runner", None)

    # Convenience pass-throughs, so training code can hold only the module.
    def parameter_groups(self):
        return self.policy.parameter_groups()

    def freeze(self, groups, frozen: bool = True):
        self.policy.freeze(groups, frozen)

    def extend(self, d_new: Optional[int] = None):
        return self.policy.extend(d_new)

    def add_prompts(self, skill_names, length: Optional[int] = None):
        return self.policy.add_prompts(skill_names, length)

    def _get(self, td: TensorDictBase, key):
        if key not in td.keys(include_nested=True):
            raise ValueError(f"VoxelPolicyModule: missing key {key!r} in the input TensorDict")
        return td.get(key)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        points = self._get(td, self.points_key)
        colors = self._get(td, self.colors_key)
        low_dim = self._get(td, self.low_dim_key)
        instructions = td[self.instruction_key] if self.instruction_key in td.keys(include_nested=True) else None
        if instructions is None:
            raise ValueError(f"VoxelPolicyModule: missing key {self.instruction_key!r} in the input TensorDict")
        mask = td.get(self.point_mask_key) if self.point_mask_key in td.keys(include_nested=True) else None
        unbatched = low_dim.dim() == 1
        if unbatched:
            points, colors, low_dim = points.unsqueeze(0), colors.unsqueeze(0), low_dim.unsqueeze(0)
            mask = None if mask is None else mask.unsqueeze(0)
            instructions = instructions if isinstance(instructions, str) else list(instructions)[:1]
        try:
            points, colors, mask = flatten_cloud(
                points, colors, mask, names=(repr(self.points_key), repr(self.colors_key), repr(self.point_mask_key))
            )
        except ValueError as err:
            raise ValueError(f"VoxelPolicyModule: {err}") from None
        b = points.shape[0]
        if low_dim.dim() != 2 or low_dim.shape != (b, self.policy.config.proprio_dim):
            raise ValueError(
                f"VoxelPolicyModule: {self.low_dim_key!r} must be ({b}, {self.policy.config.proprio_dim}), "
                f"got {tuple(low_dim.shape)}"
            )
        try:
            texts = _instructions_list(instructions, b, key=repr(self.instruction_key))
        except ValueError as err:
            raise ValueError(f"VoxelPolicyModule: {err}") from None
        # Teacher forcing for the local-feature heads: in training they read the features at
        # the demonstrated voxel; in evaluation always at the predicted one.
        target = None
        if self.policy.config.local_features:
            if HEAD_TARGET_KEY in td.keys(True):
                target = td.get(HEAD_TARGET_KEY)
            elif self.training and self.teacher_key in td.keys(True):
                target = td.get(self.teacher_key)
            if target is not None and unbatched:
                target = target.unsqueeze(0)
        out = (self._runner or self.policy)(points, colors, low_dim, texts, mask, target)
        for name, key in self.q_keys.items():
            td.set(key, out[name][0] if unbatched else out[name])
        td.set(self.features_key, out["features"][0] if unbatched else out["features"])
        return td
