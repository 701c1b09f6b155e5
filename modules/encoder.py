"""Shared temporal encoder of the multitask LiDAR-inertial controller.

Per the paper (Sec. III-C): each token passes a linear projection + ELU into a 64-d channel, a
second linear + ELU inside that channel, a causal 4-head self-attention across time and modality,
and a single-layer LSTM whose hidden state is carried from one decision to the next. Tokens are the
IMU samples from t_k to t followed by one context token ``[dp, dtheta, q, o_sys_k, o_sys(t)]``
placed last. Two affine readouts give the IMU bias (last IMU position) and the policy observation
(context position).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from .heads import ImuBiasHead

__all__ = ["EncoderOutput", "LSTMState", "SharedTemporalEncoder"]

LSTMState = tuple[Tensor, Tensor]


@dataclass
class EncoderOutput:
    """Outputs of ``SharedTemporalEncoder.forward`` for a batch of B windows of T IMU samples.

    ``bias`` (B, bias_dim): ``W_b h_t + b_b`` at the last valid IMU position. ``policy_obs``
    (B, policy_dim): ``W_r c + b_r`` at the context position. ``state``: the LSTM (h, c), each
    (1, B, d_model), after the context token, to pass to the next call. ``sequence``
    (B, T + 1, d_model): the LSTM output at every position (IMU positions 0..T-1, context at T); a
    masked IMU position repeats the output of the last valid position before it (the held state).
    """

    bias: Tensor
    policy_obs: Tensor
    state: LSTMState
    sequence: Tensor


class SharedTemporalEncoder(nn.Module):
    """Causal attention + LSTM encoder over (IMU tokens..., context token) with carried state.

    ``forward(imu (B, T, imu_dim), context (B, context_dim), imu_mask (B, T) bool or None,
    state ((1, B, d_model), (1, B, d_model)) or None) -> EncoderOutput``. ``imu_mask`` is True for a
    VALID sample (the opposite of ``nn.MultiheadAttention``'s ``key_padding_mask``, which is True to
    ignore); masked samples influence no output: their values are zeroed, they are never attended
    to, and the LSTM skips them (holds its state, as the paper does for missing inputs). The
    attention mask is causal: IMU position i sees IMU positions <= i; the context token (last) sees
    every valid IMU token. ``imu_attends_context=True`` additionally lets every IMU token see the
    context token, the paper's "the two kinds attend to each other"; that breaks causality with
    respect to the context token only (which describes the current frame, at time t), never with
    respect to later IMU samples. ``residual_norm=True`` wraps the attention in ``LayerNorm(x +
    attn(x))``; off by default because the paper lists only the four components.
    """

    def __init__(
        self,
        imu_dim: int,
        context_dim: int,
        d_model: int = 64,
        n_heads: int = 4,
        bias_dim: int = 6,
        policy_dim: int = 64,
        *,
        imu_attends_context: bool = False,
        residual_norm: bool = False,
    ) -> None:
        super().__init__()
        self.imu_dim = imu_dim
        self.context_dim = context_dim
        self.d_model = d_model
        self.n_heads = n_heads
        self.imu_attends_context = imu_attends_context
        self.residual_norm = residual_norm
        # The first projection is per token type (their widths differ); the second "reshaping
        # inside the unified channel" is shared, so both types land in one representation space.
        # No positional encoding: the causal mask already orders the tokens for the attention and
        # the LSTM is order-aware (the paper mentions none).
        self.imu_embed = nn.Sequential(nn.Linear(imu_dim, d_model), nn.ELU())
        self.context_embed = nn.Sequential(nn.Linear(context_dim, d_model), nn.ELU())
        self.shared_proj = nn.Sequential(nn.Linear(d_model, d_model), nn.ELU())
        self.attention = nn.MultiheadAttention(d_model, n_heads, batch_first=True)
        self.attn_norm: nn.Module = nn.LayerNorm(d_model) if residual_norm else nn.Identity()
        self.lstm = nn.LSTM(d_model, d_model, num_layers=1, batch_first=True)
        self.bias_head = ImuBiasHead(d_model, bias_dim)
        self.policy_readout = nn.Linear(d_model, policy_dim)

    def init_state(
        self,
        batch_size: int,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> LSTMState:
        """Zero LSTM state (h, c), each (1, batch_size, d_model); same as passing ``state=None``."""
        ref = self.bias_head.weight
        h = torch.zeros(
            1,
            batch_size,
            self.d_model,
            device=ref.device if device is None else device,
            dtype=ref.dtype if dtype is None else dtype,
        )
        return h, torch.zeros_like(h)

    def _allowed(self, n_imu: int, device: torch.device) -> Tensor:
        # (L, L) True where query i may attend to key j, L = n_imu + 1 (context last).
        length = n_imu + 1
        allowed = torch.ones(length, length, dtype=torch.bool, device=device).tril()
        if self.imu_attends_context:
            allowed[:, -1] = True
        return allowed

    def _attend(self, x: Tensor, blocked: Tensor) -> Tensor:
        y, _ = self.attention(x, x, x, attn_mask=blocked, need_weights=False)
        if self.residual_norm:
            y = self.attn_norm(x + y)
        return y

    def forward(
        self,
        imu: Tensor,
        context: Tensor,
        imu_mask: Tensor | None = None,
        state: LSTMState | None = None,
    ) -> EncoderOutput:
        """Encode one decision step; see the class docstring for shapes and the mask convention."""
        batch, n_imu, _ = imu.shape
        if state is None:
            state = self.init_state(batch, imu.device, imu.dtype)
        h0, c0 = state
        if imu_mask is not None:
            imu_mask = imu_mask.bool()
        # A complete window takes the plain path (one fused LSTM call); the check costs a host
        # sync on GPU, which is fine for batch-1 online decisions.
        all_valid = imu_mask is None or bool(imu_mask.all())
        if imu_mask is not None and not all_valid:
            # Zero masked samples first so that even NaN placeholders cannot leak through the
            # attention (0 weight x NaN value is NaN).
            imu = torch.where(imu_mask.unsqueeze(-1), imu, torch.zeros_like(imu))
        tokens = torch.cat([self.imu_embed(imu), self.context_embed(context).unsqueeze(1)], dim=1)
        tokens = self.shared_proj(tokens)
        allowed = self._allowed(n_imu, imu.device)
        if all_valid:
            attended = self._attend(tokens, ~allowed)
            sequence, (h_n, c_n) = self.lstm(attended, (h0, c0))
        else:
            assert imu_mask is not None
            sequence, (h_n, c_n) = self._masked_forward(tokens, imu_mask, allowed, h0, c0)
        last_imu = sequence[:, n_imu - 1] if n_imu > 0 else h0[0]
        return EncoderOutput(
            bias=self.bias_head(last_imu),
            policy_obs=self.policy_readout(sequence[:, n_imu]),
            state=(h_n, c_n),
            sequence=sequence,
        )

    def _masked_forward(
        self, tokens: Tensor, imu_mask: Tensor, allowed: Tensor, h0: Tensor, c0: Tensor
    ) -> tuple[Tensor, LSTMState]:
        # Attention: a key is usable when it is allowed by the causal pattern and valid (context is
        # always valid). Every token may attend to itself so that no row is fully blocked (a fully
        # blocked softmax row is NaN, and NaN poisons the backward even for discarded rows); masked
        # rows are discarded below, so that self-attention of a masked token reaches nothing.
        batch, length, d = tokens.shape
        n_imu = length - 1
        valid = torch.cat([imu_mask, imu_mask.new_ones(batch, 1)], dim=1)
        eye = torch.eye(length, dtype=torch.bool, device=tokens.device)
        ok = (allowed.unsqueeze(0) & valid.unsqueeze(1)) | eye
        blocked = (~ok).repeat_interleave(self.n_heads, dim=0)
        attended = self._attend(tokens, blocked)

        # LSTM over the valid tokens only, in order: compact them to the front (stable sort), put
        # the context right after them, and pack to the per-row length n_valid + 1, so the final
        # (h, c) is the state after the context token of each row.
        n_valid = imu_mask.sum(dim=1)
        order = torch.argsort((~imu_mask).to(torch.int8), dim=1, stable=True)
        compact = attended[:, :n_imu].gather(1, order.unsqueeze(-1).expand(-1, -1, d))
        compact = torch.cat([compact, compact.new_zeros(batch, 1, d)], dim=1)
        pos = torch.arange(length, device=tokens.device).unsqueeze(0)
        compact = torch.where(
            (pos < n_valid.unsqueeze(1)).unsqueeze(-1), compact, torch.zeros_like(compact)
        )
        compact = torch.where(
            (pos == n_valid.unsqueeze(1)).unsqueeze(-1), attended[:, n_imu:], compact
        )
        lengths = (n_valid + 1).cpu()
        if bool((lengths == lengths[0]).all()):
            # Same length in every row (always at batch 1): no packing needed, which is faster.
            used = int(lengths[0])
            out, (h_n, c_n) = self.lstm(compact[:, :used], (h0, c0))
            out = torch.cat([out, out.new_zeros(batch, length - used, d)], dim=1)
        else:
            packed = pack_padded_sequence(compact, lengths, batch_first=True, enforce_sorted=False)
            out_packed, (h_n, c_n) = self.lstm(packed, (h0, c0))
            out, _ = pad_packed_sequence(out_packed, batch_first=True, total_length=length)

        # Back to the original positions: IMU position i shows the output after the last valid
        # token <= i (index 0 of ``ext`` = the carried h0 when there is none yet), the context
        # position shows the output after the context token.
        ext = torch.cat([h0.transpose(0, 1), out], dim=1)
        idx = torch.cat([imu_mask.long().cumsum(dim=1), (n_valid + 1).unsqueeze(1)], dim=1)
        sequence = ext.gather(1, idx.unsqueeze(-1).expand(-1, -1, d))
        return sequence, (h_n, c_n)
