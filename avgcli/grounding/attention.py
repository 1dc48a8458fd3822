"""Attention over candidate regions (paper: "Visual Model", eqs. t, beta, u_loc, s_loc).

For candidate n with visual feature r_loc_n and the fused map f_m (positions p):

    t_{n,p,h} = phi_h((W_v f_m_p + b_v) (.) (W_t r_loc_n + b_t)) + w_o_h . o_{n,p}
    beta_n   = softmax_p(t_n)
    u_loc_n  = sum_p beta_{n,p} [f_m_p, o_{n,p}]
    s_loc_n  = D(u_loc_n, r_loc_n)           -> (target score, destination score)

phi_h is a linear map of the product per attention head (``heads`` maps, so that a bowl can
look at both neighbours for "middle"), which makes t a multi-head bilinear attention computed
with batched matrix products; o_{n,p} is the offset of position p from candidate n (dx, dy in
half image widths, distance, inside the box), which adds a learned locality/direction prior
and makes "left of" / "behind" readable from u_loc. r_loc_n is the candidate's visual pyramid
feature and fused feature at its box centre, its box geometry and its class. D is an MLP.

With ``text_dim`` > 0 (the default for new models) the sentence feature f_t also enters the
query (``W_t r_loc + b_t + W_q f_t``) and D (``D(u_loc, r_loc, W_d f_t)``): in the paper D sees
the language only through f_m; given it directly, "right of the box" vs "left of the book"
is decided where the offsets are.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

OFFSET_DIM = 4


def sample_at(fmap: torch.Tensor, points: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear features of ``fmap`` (B, C, h, w) at pixel ``points`` (B, N, 2) of an image of
    ``size`` (W, H) -> (B, N, C)."""
    W, H = size
    grid = torch.stack([points[..., 0] / W * 2 - 1, points[..., 1] / H * 2 - 1], -1)
    out = F.grid_sample(fmap, grid[:, :, None, :], align_corners=False)  # (B, C, N, 1)
    return out[..., 0].transpose(1, 2)


def box_geometry(boxes: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """``(x0, y0, x1, y1, area)`` normalised by the image size: (..., 5)."""
    W, H = size
    s = boxes.new_tensor([W, H, W, H])
    g = boxes / s
    area = (g[..., 2] - g[..., 0]) * (g[..., 3] - g[..., 1])
    return torch.cat([g, area[..., None]], -1)


def offsets(boxes: torch.Tensor, h: int, w: int, size: tuple[int, int]) -> torch.Tensor:
    """o_{n,p}: (B, N, h*w, 4) offsets of every map position from every candidate box."""
    W, H = size
    ys = (torch.arange(h, device=boxes.device) + 0.5) * (H / h)
    xs = (torch.arange(w, device=boxes.device) + 0.5) * (W / w)
    py, px = torch.meshgrid(ys, xs, indexing="ij")
    px, py = px.reshape(1, 1, -1), py.reshape(1, 1, -1)
    cx = (boxes[..., 0:1] + boxes[..., 2:3]) / 2
    cy = (boxes[..., 1:2] + boxes[..., 3:4]) / 2
    dx, dy = (px - cx) / (W / 2), (py - cy) / (H / 2)
    inside = (
        (px >= boxes[..., 0:1])
        & (px < boxes[..., 2:3])
        & (py >= boxes[..., 1:2])
        & (py < boxes[..., 3:4])
    )
    return torch.stack([dx, dy, torch.sqrt(dx**2 + dy**2), inside.float()], -1)


class RegionAttention(nn.Module):
    """Scores every candidate region for one expression: (E, N, 2) logits."""

    def __init__(
        self, dim: int, vis_channels: int, n_classes: int, heads: int = 4, text_dim: int = 0
    ) -> None:
        super().__init__()
        self.text_dim = text_dim
        self.n_classes = n_classes
        self.heads = heads
        self.r_loc = nn.Sequential(
            nn.Linear(vis_channels + dim + 5 + n_classes, dim), nn.LeakyReLU(0.1)
        )
        self.W_v = nn.Linear(dim, dim)
        self.W_t = nn.Linear(dim, dim)
        self.W_o = nn.Linear(OFFSET_DIM, heads, bias=False)
        self.phi = nn.Parameter(torch.randn(heads, dim) / dim**0.5)
        if text_dim:  # the sentence also steers the query and the scorer (see module doc)
            self.W_q = nn.Linear(text_dim, dim, bias=False)
            self.W_d = nn.Sequential(nn.Linear(text_dim, dim), nn.LeakyReLU(0.1))
        self.D = nn.Sequential(
            nn.Linear(heads * (dim + OFFSET_DIM) + dim * (2 if text_dim else 1), dim),
            nn.LeakyReLU(0.1),
            nn.Linear(dim, 2),
        )

    def forward(
        self,
        f_m: torch.Tensor,
        f_v3: torch.Tensor,
        img_index: torch.Tensor,
        boxes: torch.Tensor,
        classes: torch.Tensor,
        size: tuple[int, int],
        f_t: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Score candidates.

        Args:
            f_m: fused map (E, D, h, w) at stride 8, one per expression.
            f_v3: visual stride-8 pyramid level (B, C, h, w), one per image.
            img_index: (E,) image of each expression.
            boxes: candidate boxes (B, N, 4) pixels; classes: (B, N) long.
            size: image (W, H) in pixels.
            f_t: the sentence feature (E, 3V), used when built with ``text_dim``.

        Returns:
            ``(s_loc (E, N, 2) logits [target, destination], beta (E, N, heads, P))``.
        """
        centres = (boxes[..., :2] + boxes[..., 2:]) / 2
        vis = sample_at(f_v3, centres, size)[img_index]  # (E, N, C)
        fused = sample_at(f_m, centres[img_index], size)  # (E, N, D)
        onehot = F.one_hot(classes, self.n_classes).float()
        geom = torch.cat([box_geometry(boxes, size), onehot], -1)[img_index]
        r = self.r_loc(torch.cat([vis, fused, geom], -1))  # r_loc (E, N, D)
        ctx = F.avg_pool2d(f_m, 2)  # attention over stride-16 positions
        h, w = ctx.shape[2:]
        ctx = ctx.flatten(2).transpose(1, 2)  # (E, P, D)
        o = offsets(boxes, h, w, size)[img_index]  # o_{n,p} (E, N, P, 4)
        k = self.W_v(ctx)  # W_v f_m + b_v   (E, P, D)
        q = self.W_t(r)  # W_t r_loc + b_t (E, N, D)
        if self.text_dim:
            assert f_t is not None
            q = q + self.W_q(f_t)[:, None]
        qh = q[:, :, None, :] * self.phi[None, None]  # (E, N, heads, D)
        t = torch.einsum("enhd,epd->enph", qh, k) + self.W_o(o)  # (E, N, P, heads)
        beta = t.softmax(2)
        u = torch.cat(  # u_loc = sum_p beta [f_m_p, o_{n,p}]
            [torch.einsum("enph,epc->enhc", beta, ctx), torch.einsum("enph,enpc->enhc", beta, o)],
            -1,
        )
        parts = [u.flatten(2), r]
        if self.text_dim:
            parts.append(self.W_d(f_t)[:, None].expand(-1, r.shape[1], -1))
        s = self.D(torch.cat(parts, -1))  # s_loc = D(u_loc, r_loc[, f_t])
        return s, beta.permute(0, 1, 3, 2)
