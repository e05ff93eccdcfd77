"""Training losses of SPEC section 4.6.

L = CE + Lovasz + SCAL(sem) + SCAL(geo) + L_orth + L_align (+ a self-distillation term
with --self-distill).
All on flat [P, N] logits at a set of output voxels whose labels are not 255.
Lovasz-softmax: Berman et al. 2018 (classes present in the target). SCAL: the
scene-class affinity losses of MonoScene (Cao & de Charette 2022), sem_scal_loss /
geo_scal_loss: per class precision, recall and specificity of the soft prediction,
each pushed to 1 by binary cross-entropy.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F


def _bce_one(x: torch.Tensor) -> torch.Tensor:
    """BCE(x, 1) = -log(x), x clamped as F.binary_cross_entropy does (log >= -100)."""
    return -torch.clamp(torch.log(x), min=-100.0)


def ce_loss(logits, target, weight=None):
    return F.cross_entropy(logits, target.long(), weight=weight, ignore_index=255)


def lovasz_grad(gt_sorted: torch.Tensor) -> torch.Tensor:
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.cumsum(0)
    union = gts + (1.0 - gt_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if gt_sorted.numel() > 1:
        jaccard = torch.cat([jaccard[:1], jaccard[1:] - jaccard[:-1]])
    return jaccard


def lovasz_softmax(probs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """probs [P, N] softmax, target [P] (no 255 inside)."""
    losses = []
    for c in range(probs.shape[1]):
        fg = (target == c).to(probs.dtype)
        if fg.sum() == 0:
            continue
        errors = (fg - probs[:, c]).abs()
        errors_sorted, perm = torch.sort(errors, 0, descending=True)
        losses.append(torch.dot(errors_sorted, lovasz_grad(fg[perm])))
    if not losses:
        return probs.sum() * 0.0
    return torch.stack(losses).mean()


def sem_scal_loss(probs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    loss = probs.new_zeros(())
    count = 0
    for i in range(probs.shape[1]):
        p = probs[:, i]
        t = (target == i).to(probs.dtype)
        if t.sum() <= 0:
            continue
        count += 1
        nom = (p * t).sum()
        lc = probs.new_zeros(())
        if p.sum() > 0:
            lc = lc + _bce_one(nom / p.sum())
        lc = lc + _bce_one(nom / t.sum())
        if (1 - t).sum() > 0:
            lc = lc + _bce_one(((1 - p) * (1 - t)).sum() / (1 - t).sum())
        loss = loss + lc
    return loss / max(count, 1)


def geo_scal_loss(probs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    empty = probs[:, 0]
    nonempty = 1.0 - empty
    t = (target != 0).to(probs.dtype)
    inter = (t * nonempty).sum()
    loss = probs.new_zeros(())
    if nonempty.sum() > 0:
        loss = loss + _bce_one(inter / nonempty.sum())
    if t.sum() > 0:
        loss = loss + _bce_one(inter / t.sum())
    if (1 - t).sum() > 0:
        loss = loss + _bce_one(((1 - t) * empty).sum() / (1 - t).sum())
    return loss


def orth_loss(w: torch.Tensor, lam: float = 1e-6) -> torch.Tensor:
    """lambda * sum |W W^T - I| (SPEC section 4.6: the sum of the absolute entries, the
    paper's lambda |W W^T - I|, not divided by the element count), W = ssh.expand.weight
    [N (L+1)^2, C]."""
    g = w @ w.t()
    eye = torch.eye(g.shape[0], dtype=g.dtype, device=g.device)
    return lam * (g - eye).abs().sum()


def anchor_guidance_loss(m_sim: torch.Tensor, occupied: torch.Tensor):
    """Ranks the similarity higher at occupied feature voxels than at all others (the
    anchors are its top K): balanced BCE on the standardised scores. Only the ranking
    matters to the top-K, so the scores are standardised first. A training aid outside
    SPEC section 4.6 (--anchor-guidance); the top-K itself passes no gradient to M_sim."""
    s = m_sim.reshape(-1)
    t = occupied.reshape(-1)
    z = (s - s.mean()) / (s.std() + 1e-6)
    pos = t.sum().clamp(min=1.0)
    neg = (1 - t).sum().clamp(min=1.0)
    return F.binary_cross_entropy_with_logits(2.0 * z, t, pos_weight=neg / pos)


def distill_loss(student: torch.Tensor, teacher: torch.Tensor, temperature: float = 1.0):
    """Self-distillation: KL(teacher || student) of the temperature-softened class
    distributions, per voxel summed over classes and averaged, times T^2 (Hinton et al.);
    [P, N] logits, the teacher's without gradient."""
    t = temperature
    lt = F.log_softmax(teacher.detach() / t, dim=1)
    ls = F.log_softmax(student / t, dim=1)
    return (lt.exp() * (lt - ls)).sum(dim=1).mean() * t * t


def align_loss(v_voxel: torch.Tensor, v_gauss: torch.Tensor) -> torch.Tensor:
    """Symmetric KL, KL(p||q) + KL(q||p), p = softmax(V_voxel), q = softmax(V_gauss),
    per voxel summed over classes, averaged over the given (anchor) voxels [P, N]."""
    lp = F.log_softmax(v_voxel, dim=1)
    lq = F.log_softmax(v_gauss, dim=1)
    p, q = lp.exp(), lq.exp()
    return ((p - q) * (lp - lq)).sum(dim=1).mean()
