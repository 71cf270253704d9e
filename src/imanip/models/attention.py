"""Multi-head attention whose query/key projections can grow, and the feed-forward block.

Extension (iManip's ``W^scale = [W_old, W_new]``): :meth:`Attention.extend` appends
``d_new`` columns to both W_Q and W_K, split evenly over the heads, so each head's
query/key dimension grows from ``dim_head`` to ``dim_head + d_new / heads`` while the
values keep ``dim_head``. Because ``q . k`` sums over that dimension, the new columns
add ``q_new . k_new`` to every logit.

* **Outputs are unchanged at extension.** W_K_new starts at exactly zero, so
  ``k_new = 0`` and the added logit term is exactly 0.
* **The new columns can still learn.** Zeroing both blocks would leave both with zero
  gradient forever (each one's gradient is proportional to the other); W_Q_new
  therefore starts small and random, which gives W_K_new a gradient from the first
  step, and W_Q_new follows once W_K_new has moved.
* **The scale stays 1/sqrt(dim_head).** Rescaling by the extended dimension would
  change every old logit at extension; the original head dim keeps them as they were.

Extendable layers compute attention explicitly (see :meth:`Attention._attend_explicit`);
the others use the fused ``scaled_dot_product_attention``, which matters for the long
input sequences of the Perceiver's cross-attentions.
"""

from __future__ import annotations

from typing import List, Optional, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .extendable import ExtendableLinear


def split_heads(x: Tensor, heads: int) -> Tensor:
    """(B, T, heads * d) -> (B, heads, T, d)."""
    b, t, c = x.shape
    return x.view(b, t, heads, c // heads).transpose(1, 2)


def merge_heads(x: Tensor) -> Tensor:
    """(B, heads, T, d) -> (B, T, heads * d)."""
    b, h, t, d = x.shape
    return x.transpose(1, 2).reshape(b, t, h * d)


class Attention(nn.Module):
    """Multi-head (cross-)attention; ``extendable=True`` makes W_Q and W_K growable.

    Args:
        query_dim: width of the query tokens (and of the output).
        context_dim: width of the key/value tokens (default: ``query_dim``).
        heads, dim_head: heads and the width of each.
        dropout: dropout on the attention weights while training.
        extendable: build W_Q, W_K as :class:`ExtendableLinear`.
    """

    def __init__(
        self,
        query_dim: int,
        context_dim: Optional[int] = None,
        heads: int = 1,
        dim_head: int = 64,
        dropout: float = 0.0,
        extendable: bool = False,
    ):
        super().__init__()
        context_dim = context_dim or query_dim
        inner = heads * dim_head
        self.heads = heads
        self.dim_head = dim_head
        self.scale = dim_head**-0.5
        self.dropout = dropout
        self.extendable = extendable
        linear = ExtendableLinear if extendable else nn.Linear
        self.to_q = linear(query_dim, inner, bias=False)
        self.to_k = linear(context_dim, inner, bias=False)
        self.to_v = nn.Linear(context_dim, inner, bias=False)
        self.to_out = nn.Linear(inner, query_dim)

    # -- extension ----------------------------------------------------------------
    def extend(self, d_new: int, query_init_std: Optional[float] = None) -> List[nn.Parameter]:
        """Append ``d_new`` columns to W_Q and W_K (``d_new`` divisible by ``heads``)."""
        if not self.extendable:
            raise ValueError("Attention.extend: this attention was built with extendable=False")
        if d_new % self.heads:
            raise ValueError(f"Attention.extend: d_new ({d_new}) must be divisible by heads ({self.heads})")
        std = query_init_std if query_init_std is not None else self.to_q.in_features**-0.5
        return [self.to_q.extend(d_new, init="normal", init_std=std), self.to_k.extend(d_new, init="zeros")]

    @property
    def extra_qk_features(self) -> int:
        return self.to_q.extra_features if self.extendable else 0

    def _qk_heads(self, x: Tensor, proj: nn.Module):
        """Project and split into heads: (base (B,h,T,dim_head), one tensor per extension block).

        Extension blocks are split into heads block by block, so a later extension
        never regroups the columns of an earlier one.
        """
        y = proj(x)
        if not isinstance(proj, ExtendableLinear) or not len(proj.extensions):
            return split_heads(y, self.heads), []
        parts = y.split(proj.split_sizes, dim=-1)
        base = split_heads(parts[0].contiguous(), self.heads)
        return base, [split_heads(p.contiguous(), self.heads) for p in parts[1:]]

    # -- forward ------------------------------------------------------------------
    def project_keys_values(self, context: Tensor):
        """Heads-split keys (base, one tensor per extension block) and values of a context."""
        k, k_extra = self._qk_heads(context, self.to_k)
        return k, k_extra, split_heads(self.to_v(context), self.heads)

    def attend(
        self,
        q: Tensor,
        k: Tensor,
        v: Tensor,
        key_padding_mask: Optional[Tensor] = None,
        q_extra: Sequence[Tensor] = (),
        k_extra: Sequence[Tensor] = (),
        extension_rows: Optional[Sequence[Optional[Tensor]]] = None,
    ) -> Tensor:
        """q (B,h,T,d), k/v (B,h,S,d) -> (B,h,T,d); ``*_extra``: the extension blocks'
        columns, one tensor per block, each adding ``q_extra . k_extra`` to the logits.

        ``extension_rows``: per block, None (every row reads it) or a (B,) bool mask of the
        rows that do (a block owned by some skills); the other rows' logits are left as
        they were, so their outputs stay bit-identical whatever the block has learned."""
        if self.extendable:
            return self._attend_explicit(q, k, v, key_padding_mask, list(q_extra), list(k_extra), extension_rows)
        mask = None if key_padding_mask is None else (~key_padding_mask)[:, None, None, :]
        return F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0, scale=self.scale
        )

    def _attend_explicit(self, q, k, v, key_padding_mask, q_extra, k_extra, extension_rows) -> Tensor:
        # Extendable layers compute the logits explicitly, always along the same path:
        # the fused kernel picks a different algorithm once an extension bias exists,
        # which would round the old logits differently. Here the old term is computed
        # identically before and after, and the new term is exactly zero at extension
        # (W_K_new = 0), so outputs stay bit-identical.
        rows = list(extension_rows) if extension_rows is not None else [None] * len(q_extra)
        if len(rows) != len(q_extra):
            raise ValueError(f"Attention: {len(rows)} extension row masks for {len(q_extra)} extension blocks")
        logits = torch.matmul(q, k.transpose(-1, -2)) * self.scale
        # The blocks every row reads go through one matmul, as they always did.
        shared = [j for j, r in enumerate(rows) if r is None]
        if shared:
            qe = torch.cat([q_extra[j] for j in shared], dim=-1)
            ke = torch.cat([k_extra[j] for j in shared], dim=-1)
            logits = logits + torch.matmul(qe, ke.transpose(-1, -2)) * self.scale
        for j, r in enumerate(rows):
            if r is None or not bool(r.any()):
                continue
            # contiguous, as the shared blocks' concatenation is: the same arithmetic for the
            # owner's rows as when every row read the block
            term = torch.matmul(q_extra[j].contiguous(), k_extra[j].contiguous().transpose(-1, -2)) * self.scale
            logits = torch.where(r.reshape(-1, 1, 1, 1), logits + term, logits)
        if key_padding_mask is not None:
            logits = logits.masked_fill(key_padding_mask[:, None, None, :], float("-inf"))
        weights = logits.float().softmax(dim=-1).to(v.dtype)
        if self.training and self.dropout > 0:
            weights = F.dropout(weights, p=self.dropout)
        return torch.matmul(weights, v)

    def forward(self, x: Tensor, context: Optional[Tensor] = None, key_padding_mask: Optional[Tensor] = None,
                extension_rows: Optional[Sequence[Optional[Tensor]]] = None) -> Tensor:
        """x (B, T, query_dim), context (B, S, context_dim), key_padding_mask (B, S) True = ignore;
        ``extension_rows`` as :meth:`attend`'s."""
        context = x if context is None else context
        q, q_extra = self._qk_heads(x, self.to_q)
        k, k_extra, v = self.project_keys_values(context)
        out = self.attend(q, k, v, key_padding_mask, q_extra, k_extra, extension_rows)
        return self.to_out(merge_heads(out))


class GEGLU(nn.Module):
    def forward(self, x: Tensor) -> Tensor:
        x, gates = x.chunk(2, dim=-1)
        return x * F.gelu(gates)


class FeedForward(nn.Module):
    """Position-wise GEGLU MLP, as in the Perceiver."""

    def __init__(self, dim: int, mult: int = 4, dropout: float = 0.0):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(dim, dim * mult * 2), GEGLU(), nn.Dropout(dropout), nn.Linear(dim * mult, dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)
