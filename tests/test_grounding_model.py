"""The network's parts: shapes, the paper's equations, box ops, anchors (AP: test_cocoeval.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from avgcli.grounding.boxes import (
    batched_nms,
    box_iou,
    box_right,
    kmeans_anchors,
    nms,
    select_candidates,
)
from avgcli.grounding.fusion import LevelFusion, PyramidFusion
from avgcli.grounding.head import CandidateHead, above, detect
from avgcli.grounding.language import PhraseAttentionEncoder
from avgcli.grounding.model import FULL, GroundingConfig, GroundingNet, count_parameters

CLASSES = ["bottle", "bowl", "banana"]


def small(size: int = 64) -> GroundingNet:
    torch.manual_seed(0)
    cfg = GroundingConfig(vocab_size=12, classes=CLASSES, anchors=[[8, 8], [16, 16]],
                          image_size=size)  # fmt: skip
    return GroundingNet(cfg).eval()


def test_language_equations() -> None:
    torch.manual_seed(0)
    enc = PhraseAttentionEncoder(vocab_size=10, hidden=8)
    tokens = torch.tensor([[2, 3, 4, 0], [5, 6, 0, 0]])
    with torch.no_grad():
        f_t, a = enc(tokens, torch.tensor([3, 2]))
    assert f_t.shape == (2, 30) and a.shape == (2, 3, 4)
    assert torch.allclose(a.sum(-1), torch.ones(2, 3))
    assert float(a[1, :, 2:].abs().sum()) == 0.0  # padding gets no attention
    # q_m = sum_t a_{m,t} e_t with one-hot e_t: each q_m sums to 1 over the vocabulary
    assert torch.allclose(f_t.view(2, 3, 10).sum(-1), torch.ones(2, 3))


def test_fusion_is_the_papers_product() -> None:
    torch.manual_seed(0)
    fuse = LevelFusion(text_dim=6, vis_channels=4, dim=5).eval()
    f_v, f_t = torch.randn(2, 4, 3, 3), torch.randn(2, 6)
    lr = torch.nn.functional.leaky_relu
    want = lr(fuse.W_t(f_t), 0.1)[:, :, None, None] * lr(fuse.W_v(f_v), 0.1)
    assert torch.allclose(fuse(f_v, f_t), want)


@pytest.mark.parametrize("training", [False, True])
def test_fusion_computed_per_image_equals_the_equations(training: bool) -> None:
    """Per-image W_v and the split merges give what the equations give, in eval mode and in
    training mode (every image with the same number of expressions, as training draws them:
    batch norm sees the same statistics), gradients included."""
    torch.manual_seed(0)
    fusion = PyramidFusion(text_dim=6, vis_channels=[8, 4, 3], dim=5).train(training)
    f_v = [torch.randn(3, c, s, s, requires_grad=True) for c, s in ((8, 2), (4, 4), (3, 8))]
    f_t = torch.randn(6, 6, requires_grad=True)
    img_index = torch.arange(3).repeat_interleave(2)
    state = {k: v.clone() for k, v in fusion.state_dict().items()}
    got = fusion(f_v, f_t, img_index)
    g_got = torch.autograd.grad(got.square().sum(), [*f_v, f_t])
    fusion.load_state_dict(state)  # the running statistics as before the first pass
    want = fusion.as_written(f_v, f_t, img_index)
    g_want = torch.autograd.grad(want.square().sum(), [*f_v, f_t])
    assert got.shape == (6, 5, 8, 8)
    assert torch.allclose(got, want, atol=1e-5)
    for a, b in zip(g_got, g_want, strict=True):
        assert torch.allclose(a, b, atol=1e-4)


def test_small_network_shapes_and_scores() -> None:
    net = small()
    with torch.no_grad():
        vis = net.visual(torch.rand(2, 3, 64, 64))
        assert [tuple(v.shape[2:]) for v in vis.f_v] == [(2, 2), (4, 4), (8, 8)]
        f_t = net.text(torch.tensor([[2, 3, 4], [5, 6, 7]]), torch.tensor([3, 3]))
        boxes = torch.tensor([[[0, 0, 10, 10.0], [20, 20, 40, 40]]] * 2)
        s, _ = net.ground(vis, f_t, torch.tensor([0, 1]), boxes, torch.tensor([[0, 1]] * 2))
    assert s.shape == (2, 2, 2)
    assert len(detect(net.head, vis.raw)) == 2


@pytest.mark.slow
def test_full_configuration_forward_at_256() -> None:
    cfg = GroundingConfig(vocab_size=80, classes=CLASSES, anchors=[[20, 20]], **FULL)
    net = GroundingNet(cfg).eval()
    with torch.no_grad():
        vis = net.visual(torch.rand(1, 3, 256, 256))
    assert [tuple(v.shape[1:]) for v in vis.f_v] == [(1024, 8, 8), (512, 16, 16), (256, 32, 32)]
    assert 40e6 < count_parameters(net.backbone) < 41e6


def test_stem_stride_keeps_the_pyramid_and_the_parameters() -> None:
    """The stem at stride 2 (new models) gives the same map sizes and parameters as Darknet-53's
    stride-1 stem (folders without the field load as that), and runs no layer at full size."""
    from avgcli.grounding.darknet import Darknet53

    torch.manual_seed(0)
    x = torch.rand(1, 3, 64, 64)
    one, two = Darknet53(0.125, (1, 1, 1, 1, 1), 1), Darknet53(0.125, (1, 1, 1, 1, 1), 2)
    assert count_parameters(one) == count_parameters(two)
    assert [f.shape for f in one(x)] == [f.shape for f in two(x)] == [
        (1, 32, 8, 8), (1, 64, 4, 4), (1, 128, 2, 2)]
    assert tuple(two.stem(x).shape[2:]) == (32, 32) and tuple(one.stem(x).shape[2:]) == (64, 64)
    cfg = GroundingConfig(vocab_size=8, classes=CLASSES, anchors=[[8, 8]])
    assert cfg.stem_stride == 2
    old = cfg.to_json()
    del old["stem_stride"]
    assert GroundingConfig.from_json(old).stem_stride == 1
    assert GroundingConfig.from_json(cfg.to_json()).stem_stride == 2
    with pytest.raises(ValueError, match="stem_stride"):
        Darknet53(stem_stride=4)


def test_head_loss_decreases_on_one_box() -> None:
    torch.manual_seed(0)
    head = CandidateHead(8, [[10.0, 10.0], [30.0, 30.0]], 3)
    feat = torch.randn(1, 8, 8, 8)
    gt = torch.tensor([[[20.0, 20.0, 32.0, 32.0]]])
    cls, mask = torch.tensor([[1]]), torch.tensor([[True]])
    opt = torch.optim.Adam(head.parameters(), 1e-2)
    first = None
    for _ in range(60):
        loss = head.loss(head(feat), gt, cls, mask)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first / 4
    boxes, _, classes = detect(head, head(feat))[0]
    assert int(classes[0]) == 1 and float(box_iou(boxes[:1], gt[0])[0, 0]) > 0.5


def test_nms_matches_brute_force() -> None:
    g = torch.Generator().manual_seed(1)
    xy = torch.rand(40, 2, generator=g) * 50
    boxes = torch.cat([xy, xy + 10 + torch.rand(40, 2, generator=g) * 10], 1)
    scores = torch.rand(40, generator=g)
    keep = nms(boxes, scores, 0.4).tolist()
    ref: list[int] = []
    for i in scores.argsort(descending=True).tolist():
        if all(float(box_iou(boxes[i : i + 1], boxes[j : j + 1])) <= 0.4 for j in ref):
            ref.append(i)
    assert keep == ref


@pytest.mark.parametrize("k", [1, 5, 24, 10_000])
def test_candidate_selection_is_per_class_then_agnostic_nms(k: int) -> None:
    """The one-pass selection gives what per-class NMS, then class-agnostic NMS, then the
    first k give, on 2 000 crowded boxes of three classes."""
    g = torch.Generator().manual_seed(2)
    n = 2000
    xy = torch.rand(n, 2, generator=g) * 120
    boxes = torch.cat([xy, xy + 8 + torch.rand(n, 2, generator=g) * 30], 1)
    scores = torch.rand(n, generator=g)
    classes = torch.randint(0, 3, (n,), generator=g)
    two_stage = batched_nms(boxes, scores, classes, 0.45)
    two_stage = two_stage[nms(boxes[two_stage], scores[two_stage], 0.6)][:k]
    got = select_candidates(boxes, scores, classes, 0.45, 0.6, k)
    assert got.tolist() == two_stage.tolist() and len(got) == min(k, len(two_stage))
    assert select_candidates(boxes[:0], scores[:0], classes[:0], 0.45, 0.6, k).numel() == 0


def test_default_candidates_are_the_faint_ones_over_the_default_score() -> None:
    """One detection pass at the faint threshold serves both: filtered at the default score,
    it is what a pass at the default score gives (an untrained head: thousands of boxes)."""
    net = small()
    with torch.no_grad():
        raw = net.visual(torch.rand(3, 3, 64, 64)).raw
    faint = detect(net.head, raw, score_threshold=0.01)
    for k in (2, 24):
        low = detect(net.head, raw, score_threshold=0.01, max_candidates=k)
        for t in (0.05, 0.1, 0.25):
            want = detect(net.head, raw, score_threshold=t, max_candidates=k)
            for got, ref in zip((above(d, t) for d in low), want, strict=True):
                assert all(torch.equal(a, b) for a, b in zip(got, ref, strict=True))
    assert sum(len(d[0]) for d in faint) > 0


def test_box_right_needs_centre_and_iou() -> None:
    true = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    pred = torch.tensor([[1.0, 1.0, 11.0, 11.0], [5.0, 5.0, 25.0, 25.0]])
    assert box_right(pred, true).flatten().tolist() == [True, False]


def test_kmeans_anchors() -> None:
    wh = np.array([[10, 10]] * 20 + [[50, 40]] * 20, float)
    a = kmeans_anchors(wh, 2)
    assert np.allclose(a, [[10, 10], [50, 40]])


def test_select_and_tra_rule() -> None:
    from avgcli.grounding.evaluate import instruction_correct
    from avgcli.grounding.infer import select
    from avgcli.grounding.scores import SceneScores

    boxes = torch.tensor(
        [[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10], [0, 30, 30, 60.0], [60, 0, 70, 10]]
    )
    sc = SceneScores(
        boxes=boxes,
        det_scores=torch.tensor([0.9, 0.9, 0.9, 0.9, 0.3]),
        classes=torch.tensor([0, 0, 0, 1, 0]),
        probs=[],
    )
    probs = torch.tensor([[0.9, 0.0], [0.8, 0.0], [0.1, 0.0], [0.0, 0.9], [0.99, 0.0]])
    cands, dest = select(sc, probs, CLASSES, wants_destination=True)
    assert cands == [0, 1] and dest == 3  # the 0.3 detection does not take part
    assert select(sc, probs, CLASSES, False, single=True) == ([0], None)
    target = torch.tensor([True, True, False, False])
    gt = boxes[:4]
    assert instruction_correct(sc, cands, dest, gt, target, 3)
    assert not instruction_correct(sc, [0], dest, gt, target, 3)  # a bottle missing
    assert not instruction_correct(sc, cands, None, gt, target, 3)  # destination missing


def test_landmark_attention_loss_rewards_looking_at_the_landmark() -> None:
    """L_lm is ~0 when head 0 attends inside the landmark's box, large when it looks away,
    and zero without relational expressions; a landmark smaller than a cell owns its cell."""
    from avgcli.grounding.train import landmark_attention_loss

    h = w = 16
    boxes = torch.tensor([[[96.0, 96.0, 160.0, 160.0], [0.0, 0.0, 20.0, 20.0], [3, 3, 5, 5]]])
    img = torch.zeros(1, dtype=torch.long)
    valid = torch.ones(1, 3)
    on_box = torch.zeros(1, 3, 2, h * w)
    on_box[..., 8 * w + 8] = 1.0  # the cell centred at (136, 136), inside box 0
    away = torch.zeros(1, 3, 2, h * w)
    away[..., 15 * w + 15] = 1.0  # the far corner
    lm0 = torch.tensor([0])
    assert float(landmark_attention_loss(on_box, boxes, img, lm0, valid, (256, 256))) < 1e-5
    assert float(landmark_attention_loss(away, boxes, img, lm0, valid, (256, 256))) > 10
    tiny = torch.zeros(1, 3, 2, h * w)
    tiny[..., 0] = 1.0  # cell (0, 0) holds the 2-px landmark's centre
    small = landmark_attention_loss(tiny, boxes, img, torch.tensor([2]), valid, (256, 256))
    assert float(small) < 1e-5
    none = landmark_attention_loss(away, boxes, img, torch.tensor([-1]), valid, (256, 256))
    assert float(none) == 0.0


def test_rescale_scales_pictures_and_boxes_together() -> None:
    from avgcli.grounding.train import rescale

    img = torch.zeros(1, 3, 64, 64)
    img[..., 16:32, 32:48] = 1.0  # a white square, x 32..48, y 16..32
    boxes = torch.tensor([[[32.0, 16.0, 48.0, 32.0]]])
    small_img, small_boxes = rescale(img, boxes, 32)
    assert small_img.shape == (1, 3, 32, 32)
    assert torch.allclose(small_boxes, boxes / 2)
    x0, y0, x1, y1 = small_boxes[0, 0].long().tolist()
    assert float(small_img[0, 0, y0 + 1 : y1 - 1, x0 + 1 : x1 - 1].min()) == 1.0  # moved with it
    assert float(small_img[0, 0, :, : x0 - 1].max()) == 0.0
    assert float(small_img.min()) >= 0.0 and float(small_img.max()) <= 1.0
    same, same_boxes = rescale(img, boxes, 64)
    assert same is img and same_boxes is boxes


def test_ground_at_another_size_is_the_network_built_for_that_size() -> None:
    """Multi-scale training: the same weights on a 32-pixel picture, told its size, score as
    a network configured for 32 pixels (the size only normalises positions)."""
    net64, net32 = small(64), small(32)
    net32.load_state_dict(net64.state_dict())
    img = torch.rand(1, 3, 32, 32)
    tok, n = torch.tensor([[2, 3, 4]]), torch.tensor([3])
    boxes = torch.tensor([[[2.0, 2, 12, 14], [16, 10, 30, 28]]])
    cls = torch.tensor([[0, 1]])
    with torch.no_grad():
        vis = net64.visual(img)
        a, beta_a = net64.ground(vis, net64.text(tok, n), torch.tensor([0]), boxes, cls, (32, 32))
        b, beta_b = net32.ground(net32.visual(img), net32.text(tok, n), torch.tensor([0]), boxes,
                                 cls)  # fmt: skip
        c, _ = net64.ground(vis, net64.text(tok, n), torch.tensor([0]), boxes, cls)
    assert torch.allclose(a, b) and torch.allclose(beta_a, beta_b)
    assert not torch.allclose(a, c)  # without the size the positions would be misread
