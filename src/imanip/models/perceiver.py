"""The Extendable PerceiverIO of iManip.

Inputs are one sequence ``X = [X_voxel, X_language, X_proprio]`` plus the action prompts
of every skill learned so far. A small set of latents cross-attends to the inputs, is
refined by ``depth`` self-attention blocks whose W_Q and W_K can grow
(:meth:`ExtendablePerceiverIO.extend`, see :mod:`imanip.models.attention`), and the
voxel tokens finally cross-attend back to the latents (the latent decoder), giving one
output token per voxel patch.

Action prompts (:meth:`ExtendablePerceiverIO.add_prompts`): ``prompt_length`` learned
tokens per skill, held in a ``ParameterDict`` keyed by skill name. All prompts take
part for every sample, whatever its skill, as the paper concatenates old and new
prompts. They are read by the same input cross-attention (same W_Q, W_K, W_V, same
output projection), but each skill's prompt has its own softmax and a learned gate
``tanh(g_s)``, ``g_s = 0`` at first, on what it adds:

    attn_out = softmax(q K_in^T) V_in + sum_s tanh(g_s) softmax(q K_s^T) V_s

Skill heads (:meth:`ExtendablePerceiverIO.own`) make a new skill's prompt and its stage's
W_Q/W_K columns private: only the rows routed to the owning skill read them, every other
row computes exactly what it computed before they existed, whatever they learn.

Why not one joint softmax over inputs and prompts: any prompt with non-zero attention
weight would renormalise the weights of the old inputs, so outputs could not stay
unchanged when a skill is added, and zero weight (a -inf logit) would never learn. The
gate makes adding prompts leave outputs bit-identical while the gate itself gets a
gradient from the first step (the prompts follow once it is non-zero).
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import torch
from torch import Tensor, nn

from .attention import Attention, FeedForward, merge_heads, split_heads
from .conditioning import LanguageBias, pooled_language


def validate_skill_name(name) -> str:
    if not isinstance(name, str) or not name:
        raise ValueError(f"skill name: expected a non-empty str, got {name!r}")
    if "." in name:
        raise ValueError(f"skill name {name!r}: '.' is not allowed (it separates parameter names)")
    return name


class LatentBlock(nn.Module):
    """Pre-norm self-attention (extendable Q/K) and feed-forward, both residual."""

    def __init__(self, dim: int, heads: int, dim_head: int, dropout: float, ff_mult: int):
        super().__init__()
        self.attn_norm = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads=heads, dim_head=dim_head, dropout=dropout, extendable=True)
        self.ff_norm = nn.LayerNorm(dim)
        self.ff = FeedForward(dim, mult=ff_mult)

    def forward(self, x: Tensor, extension_rows=None) -> Tensor:
        x = x + self.attn(self.attn_norm(x), extension_rows=extension_rows)
        return x + self.ff(self.ff_norm(x))


class ExtendablePerceiverIO(nn.Module):
    """Voxel patch tokens + language + proprio (+ prompts) -> one output token per patch.

    Args:
        num_patches: voxel tokens per sample (``(V / patch)^3``).
        token_dim: width of the input tokens (voxel, proprio, projected language).
        lang_dim, lang_max_length: width and length of the language encoder's output.
        num_latents, latent_dim: the latent array.
        depth, latent_heads, latent_dim_head: the latent self-attention stack.
        cross_heads, cross_dim_head: the input and output cross-attentions.
        ff_mult: feed-forward expansion.
        input_dropout, attn_dropout, decoder_dropout: attention-weight dropout of the
            input cross-attention, the latent blocks and the latent decoder (PerAct:
            0.1, 0.1, 0.0).
        language_bias: add the pooled instruction to every voxel token
            (:class:`~imanip.models.conditioning.LanguageBias`).
    """

    TYPE_VOXEL, TYPE_LANGUAGE, TYPE_PROPRIO, TYPE_PROMPT = range(4)

    def __init__(
        self,
        *,
        num_patches: int,
        token_dim: int,
        lang_dim: int,
        lang_max_length: int,
        num_latents: int,
        latent_dim: int,
        depth: int,
        latent_heads: int,
        latent_dim_head: int,
        cross_heads: int,
        cross_dim_head: int,
        ff_mult: int = 4,
        input_dropout: float = 0.1,
        attn_dropout: float = 0.1,
        decoder_dropout: float = 0.0,
        language_bias: bool = False,
    ):
        super().__init__()
        self.num_patches = num_patches
        self.token_dim = token_dim
        self.lang_dim = lang_dim
        self.lang_max_length = lang_max_length
        self.voxel_pos = nn.Parameter(torch.randn(num_patches, token_dim) * 0.02)
        self.lang_proj = nn.Linear(lang_dim, token_dim)
        self.lang_pos = nn.Parameter(torch.randn(lang_max_length, token_dim) * 0.02)
        self.type_embed = nn.Parameter(torch.randn(4, token_dim) * 0.02)
        # the pooled instruction on every voxel token (imanip.models.conditioning)
        self.language_bias = LanguageBias(lang_dim, token_dim) if language_bias else None

        self.latents = nn.Parameter(torch.randn(num_latents, latent_dim))
        self.cross_norm_latents = nn.LayerNorm(latent_dim)
        self.cross_norm_context = nn.LayerNorm(token_dim)
        self.cross_attn = Attention(latent_dim, token_dim, cross_heads, cross_dim_head, dropout=input_dropout)
        self.cross_ff_norm = nn.LayerNorm(latent_dim)
        self.cross_ff = FeedForward(latent_dim, mult=ff_mult)

        self.blocks = nn.ModuleList(
            LatentBlock(latent_dim, latent_heads, latent_dim_head, attn_dropout, ff_mult) for _ in range(depth)
        )

        self.decoder_norm_query = nn.LayerNorm(token_dim)
        self.decoder_norm_latents = nn.LayerNorm(latent_dim)
        self.decoder_attn = Attention(token_dim, latent_dim, cross_heads, cross_dim_head, dropout=decoder_dropout)

        self.prompts = nn.ParameterDict()
        self.prompt_gates = nn.ParameterDict()
        #: prompts read only by the rows routed to their skill (:meth:`own`); the others
        #: are read by every row, as the paper has it
        self.owned_prompts: set = set()
        #: per extension block (in order), the skills whose rows alone read it, or None (all rows)
        self.extension_owners: List[Optional[tuple]] = []

    # -- growth -------------------------------------------------------------------
    @property
    def skills(self) -> List[str]:
        return list(self.prompts.keys())

    def add_prompts(self, skill_names: Sequence[str], length: int = 16) -> List[nn.Parameter]:
        """One ``(length, token_dim)`` prompt and one zero gate per new skill."""
        names = [validate_skill_name(n) for n in ([skill_names] if isinstance(skill_names, str) else skill_names)]
        if len(set(names)) != len(names):
            raise ValueError(f"add_prompts: duplicate skill names in {names}")
        known = [n for n in names if n in self.prompts]
        if known:
            raise ValueError(f"add_prompts: skills already have prompts: {known}")
        if int(length) != length or length < 1:
            raise ValueError(f"add_prompts: length must be a positive int, got {length!r}")
        ref = self.type_embed
        new: List[nn.Parameter] = []
        for name in names:
            self.prompts[name] = nn.Parameter(torch.randn(int(length), self.token_dim, device=ref.device) * 0.02)
            self.prompt_gates[name] = nn.Parameter(torch.zeros((), device=ref.device))
            new += [self.prompts[name], self.prompt_gates[name]]
        return new

    def extend(self, d_new: int) -> List[nn.Parameter]:
        """Append ``d_new`` W_Q/W_K columns in every latent self-attention block."""
        new: List[nn.Parameter] = []
        for block in self.blocks:
            new += block.attn.extend(d_new)
        self.extension_owners.append(None)
        return new

    @property
    def extension_blocks(self) -> int:
        return len(self.extension_owners)

    def own(self, skills: Sequence[str], prompts: Sequence[str] = (), extensions: Sequence[int] = ()) -> None:
        """Make growth private to some skills: the prompts of ``prompts`` are read only by
        the rows routed to that very skill, the extension blocks ``extensions`` only by rows
        routed to one of ``skills`` (``forward``'s ``routes``). Every other row computes
        exactly what it computed before, so the owned parts may learn without moving it."""
        skills = tuple(validate_skill_name(s) for s in skills)
        for name in prompts:
            if name not in self.prompts:
                raise ValueError(f"own: no prompt for skill {name!r}; prompts: {self.skills}")
            if name not in skills:
                raise ValueError(f"own: the prompt of {name!r} can only be owned by {name!r}, not by {list(skills)}")
            if name in self.owned_prompts:
                raise ValueError(f"own: the prompt of {name!r} is owned already")
        for j in extensions:
            if not 0 <= int(j) < self.extension_blocks:
                raise ValueError(f"own: extension block {j} does not exist (there are {self.extension_blocks})")
            if self.extension_owners[int(j)] is not None:
                raise ValueError(f"own: extension block {j} is owned already by {list(self.extension_owners[int(j)])}")
        self.owned_prompts.update(prompts)
        for j in extensions:
            self.extension_owners[int(j)] = skills

    # -- forward ------------------------------------------------------------------
    def _prompt_term(self, q: Tensor, names: Sequence[str]) -> Optional[Tensor]:
        """Gated prompt attention of the skills ``names`` for latent queries q (1, h, N, d)."""
        if not len(names):
            return None
        attn = self.cross_attn
        by_length: Dict[int, List[str]] = {}
        for name in names:
            by_length.setdefault(int(self.prompts[name].shape[0]), []).append(name)
        total = None
        for length, names in by_length.items():
            # Prompts of one length go through together: (S, L, D) -> one softmax per skill.
            prompts = torch.stack([self.prompts[n] for n in names]) + self.type_embed[self.TYPE_PROMPT]
            ctx = self.cross_norm_context(prompts).reshape(1, len(names) * length, -1)
            k, _, v = attn.project_keys_values(ctx)  # (1, h, S*L, d)
            h, d = k.shape[1], k.shape[-1]
            logits = torch.matmul(q, k.transpose(-1, -2)) * attn.scale  # (1, h, N, S*L)
            weights = logits.float().reshape(*logits.shape[:-1], len(names), length).softmax(dim=-1)
            per_skill = torch.einsum("bhnsl,bhsld->bhnsd", weights.to(v.dtype), v.reshape(1, h, len(names), length, d))
            gates = torch.tanh(torch.stack([self.prompt_gates[n] for n in names])).to(per_skill.dtype)
            term = (per_skill * gates[:, None]).sum(dim=-2)
            total = term if total is None else total + term
        return total

    def _with_prompts(self, out: Tensor, q: Tensor, routes: Optional[Sequence[str]], bsz: int) -> Tensor:
        """The cross-attention's output plus the prompt terms each row reads: every prompt
        nobody owns, and its own skill's owned prompt (in the order the prompts were added,
        in one term, so a row computes what it computed before others' prompts existed)."""
        if not len(self.prompts):
            return out
        shared = [n for n in self.prompts if n not in self.owned_prompts]
        result = out
        if shared:
            result = out + self._prompt_term(q, shared).to(out.dtype)
        for name in sorted(self.owned_prompts):
            rows = self._rows(routes, (name,), bsz, out.device)
            if bool(rows.any()):
                own = [n for n in self.prompts if n in shared or n == name]
                result = torch.where(rows.reshape(-1, 1, 1, 1), out + self._prompt_term(q, own).to(out.dtype), result)
        return result

    def _rows(self, routes: Optional[Sequence[str]], skills, bsz: int, device) -> Tensor:
        """(B,) bool: the rows routed to one of ``skills``."""
        if routes is None:
            return torch.zeros(bsz, dtype=torch.bool, device=device)
        if len(routes) != bsz:
            raise ValueError(f"ExtendablePerceiverIO: routes must name one skill per row ({bsz}), got {len(routes)}")
        return torch.tensor([r in skills for r in routes], dtype=torch.bool, device=device)

    def forward(
        self, voxel_tokens: Tensor, lang_tokens: Tensor, lang_pad_mask: Tensor, proprio_token: Tensor,
        pooled: Optional[Tensor] = None, routes: Optional[Sequence[str]] = None,
    ) -> tuple[Tensor, Tensor]:
        """-> (output tokens (B, num_patches, token_dim), latents (B, num_latents, latent_dim)).

        ``pooled``: the instruction already pooled (:func:`pooled_language`) by a caller that
        needs it too; computed here when the language bias needs it and none is given.
        ``routes``: each row's skill head ("" for none), which decides whether the row reads
        the owned prompts and extension blocks (:meth:`own`); None reads none of them."""
        bsz = voxel_tokens.shape[0]
        if voxel_tokens.shape[1:] != (self.num_patches, self.token_dim):
            raise ValueError(
                f"ExtendablePerceiverIO: voxel tokens must be (B, {self.num_patches}, {self.token_dim}), "
                f"got {tuple(voxel_tokens.shape)}"
            )
        if lang_tokens.dim() != 3 or lang_tokens.shape[0] != bsz or lang_tokens.shape[2] != self.lang_dim:
            raise ValueError(
                f"ExtendablePerceiverIO: language tokens must be ({bsz}, L, {self.lang_dim}), got {tuple(lang_tokens.shape)}"
            )
        if lang_tokens.shape[1] > self.lang_max_length:
            raise ValueError(
                f"ExtendablePerceiverIO: at most {self.lang_max_length} language tokens, got {lang_tokens.shape[1]}"
            )
        if lang_pad_mask.shape != lang_tokens.shape[:2]:
            raise ValueError(
                f"ExtendablePerceiverIO: language pad mask must be {tuple(lang_tokens.shape[:2])}, "
                f"got {tuple(lang_pad_mask.shape)}"
            )
        if lang_pad_mask.dtype != torch.bool:
            # a 0/1 mask could mean either convention (Hugging Face's marks real tokens)
            raise ValueError(f"ExtendablePerceiverIO: language pad mask must be bool, True marking padding; "
                             f"got {lang_pad_mask.dtype}")
        if proprio_token.shape != (bsz, 1, self.token_dim):
            raise ValueError(
                f"ExtendablePerceiverIO: proprio token must be ({bsz}, 1, {self.token_dim}), got {tuple(proprio_token.shape)}"
            )
        n_lang = lang_tokens.shape[1]
        # As PerAct tiles proprioception over the voxel grid, every voxel token carries it:
        # a single proprio token among hundreds is nearly invisible to one softmax, and
        # "where is the gripper, is it open, how far along are we" decides the next keyframe.
        vox = voxel_tokens + self.voxel_pos + self.type_embed[self.TYPE_VOXEL] + proprio_token
        if self.language_bias is not None:
            if pooled is None:
                pooled = pooled_language(lang_tokens, lang_pad_mask)
            elif pooled.shape != (bsz, self.lang_dim):
                raise ValueError(
                    f"ExtendablePerceiverIO: pooled instruction must be ({bsz}, {self.lang_dim}), got {tuple(pooled.shape)}"
                )
            vox = vox + self.language_bias(pooled).to(vox.dtype)
        lang = self.lang_proj(lang_tokens) + self.lang_pos[:n_lang] + self.type_embed[self.TYPE_LANGUAGE]
        prop = proprio_token + self.type_embed[self.TYPE_PROPRIO]
        context = self.cross_norm_context(torch.cat([vox, lang, prop], dim=1))
        pad = torch.cat(
            [lang_pad_mask.new_zeros(bsz, self.num_patches), lang_pad_mask, lang_pad_mask.new_zeros(bsz, 1)],
            dim=1,
        )

        attn = self.cross_attn
        # The latents are the same for every sample, so their queries (and the prompt
        # term, which depends on nothing else) are computed once and broadcast.
        q = split_heads(attn.to_q(self.cross_norm_latents(self.latents).unsqueeze(0)), attn.heads)
        k, _, v = attn.project_keys_values(context)
        out = attn.attend(q.expand(bsz, -1, -1, -1), k, v, key_padding_mask=pad)
        out = self._with_prompts(out, q, routes, bsz)
        latents = self.latents + attn.to_out(merge_heads(out))
        latents = latents + self.cross_ff(self.cross_ff_norm(latents))

        extension_rows = None
        if any(o is not None for o in self.extension_owners):
            extension_rows = [None if o is None else self._rows(routes, o, bsz, latents.device)
                              for o in self.extension_owners]
        for block in self.blocks:
            latents = block(latents, extension_rows)

        decoded = self.decoder_attn(self.decoder_norm_query(vox), self.decoder_norm_latents(latents))
        return vox + decoded, latents
