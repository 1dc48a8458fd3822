"""The language model (paper: "Language model", after MAttNet's phrase attention).

Equations as in the paper, for an instruction w_1..w_T:

    e_t = One-hot(w_t)                               -> ``e``  (B, T, V)
    h_t = [GRU_fwd(e_t, h_{t-1}), GRU_bwd(e_t, h_{t+1})] -> ``h``  (B, T, 2H)
    a_{m,t} = softmax_t(s_m . h_t),  m in {subj, loc, rel}  -> ``a``  (B, 3, T)
    q_m = sum_t a_{m,t} e_t                             -> ``q``  (B, 3, V)
    f_t = [q_subj, q_loc, q_rel]                        -> ``f_t`` (B, 3V)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MODULES = ("subj", "loc", "rel")


class PhraseAttentionEncoder(nn.Module):
    """One-hot words -> Bi-GRU -> three phrase attentions -> f_t of size ``3 * vocab_size``."""

    def __init__(self, vocab_size: int, hidden: int = 64) -> None:
        super().__init__()
        self.vocab_size = vocab_size
        self.gru = nn.GRU(vocab_size, hidden, batch_first=True, bidirectional=True)
        # s_m: one trainable vector per module (MAttNet's Linear(hidden -> 1) per module).
        self.s = nn.Parameter(torch.randn(len(MODULES), 2 * hidden) * 0.1)
        self.out_dim = len(MODULES) * vocab_size

    def forward(
        self, tokens: torch.Tensor, lengths: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens`` (B, T) word indices (0 = pad), ``lengths`` (B,) -> ``f_t`` (B, 3V) and the
        word attention ``a`` (B, 3, T)."""
        B, T = tokens.shape
        e = F.one_hot(tokens, self.vocab_size).float()  # e_t
        packed = nn.utils.rnn.pack_padded_sequence(
            e, lengths.cpu().clamp(min=1), batch_first=True, enforce_sorted=False
        )
        h, _ = self.gru(packed)
        h, _ = nn.utils.rnn.pad_packed_sequence(h, batch_first=True, total_length=T)  # h_t
        logits = torch.einsum("md,btd->bmt", self.s, h)  # s_m . h_t
        mask = torch.arange(T, device=tokens.device)[None, :] < lengths.to(tokens.device)[:, None]
        a = logits.masked_fill(~mask[:, None, :], float("-inf")).softmax(-1)  # a_{m,t}
        q = torch.einsum("bmt,btv->bmv", a, e)  # q_m = sum_t a_{m,t} e_t
        return q.reshape(B, -1), a  # f_t = [q_subj, q_loc, q_rel]
