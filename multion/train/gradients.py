"""The gradient of one PPO minibatch: per-loss gradients, the ranks' average, clipping.

The objective is ``terms["ppo"]`` (PPO's total: policy + value + entropy) plus one term per
auxiliary loss, ``terms["aux/<name>"]`` = its weight x its loss (only weights > 0).  How the
summed gradient is clipped is ``loss.aux_grad_mode``:

- ``joint`` (the default and the reference's): one backward pass of the sum; the summed gradient is
  clipped to ``ppo.max_grad_norm`` as a whole (``torch.nn.utils.clip_grad_norm_``).  Large
  auxiliary gradients then take PPO's share of the clip budget: at initialisation PPO's gradient
  norm is about 0.3 and each 0.25-weighted auxiliary loss adds 0.3-0.8, so with max_grad_norm 0.2
  the RL part is scaled by about 1/4.
- ``separate``: PPO's gradient and the auxiliary terms' summed gradient are taken apart, by two
  ``torch.autograd.grad`` calls over the same graph (the first with ``retain_graph``: two backward
  passes instead of one); PPO's is clipped to
  ``ppo.max_grad_norm``, the auxiliary one to ``loss.aux_max_grad_norm``, and the two are added.
  Without auxiliary terms it is ``joint``.
  ``loss.aux_clip_every=N`` > 1 measures the two factors so only on every N-th minibatch of an
  update (the first included) and reuses them in between: one backward pass of the sum with each
  term scaled by its factor, then clipped as a whole to the two clips' sum (the most the exact
  mode's gradient can be), so a minibatch whose gradient jumps is still bounded.

Per-loss norms (``per_loss=True``, the trainer's ``ppo.diagnostics_every``) take one backward pass
per auxiliary term (``torch.autograd.grad`` over the retained graph): in ``joint`` mode on top of
the one backward (PPO's gradient is the total minus the auxiliary ones), in ``separate`` mode in
place of the one pass of the auxiliary sum.  The gradient the
optimizer steps with is the same with or without them.

Data-parallel runs: every gradient is averaged over the ranks before any norm or clip, so each
rank clips the job's mean gradient, as one rank with all the envs would.  ``joint`` goes through
``Distributed.average_gradients``; the pieces of ``separate`` (and the per-loss
gradients) go through one ``Distributed.all_reduce_sum_`` of them all and the loss.
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import torch

GRAD_MODES = ("joint", "separate")
"""Valid ``loss.aux_grad_mode`` values (see the module docstring)."""

CLIP_EPS = 1e-6
"""Added to the norm in the clip factor, as ``torch.nn.utils.clip_grad_norm_`` does."""

Grads = List[Optional[torch.Tensor]]


def grad_norm(grads: Sequence[Optional[torch.Tensor]]) -> float:
    """Global L2 norm of a list of gradients (``None`` counts as zero), as ``clip_grad_norm_`` measures it."""
    gs = [g.detach() for g in grads if g is not None]
    if not gs:
        return 0.0
    return float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in gs])))


def clip_factor(norm: float, max_norm: float) -> float:
    """What clipping to ``max_norm`` scales a gradient of global norm ``norm`` by:
    ``min(1, max_norm / (norm + 1e-6))`` (``clip_grad_norm_``'s factor)."""
    return min(1.0, float(max_norm) / (float(norm) + CLIP_EPS))


def sum_terms(terms: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """The objective: PPO's term plus the weighted auxiliary ones, added in their order."""
    total = terms["ppo"]
    for k, v in terms.items():
        if k != "ppo":
            total = total + v
    return total


def loss_grads(loss: torch.Tensor, params: Sequence[torch.Tensor], retain_graph: bool) -> Grads:
    """d loss / d params (``None`` where a parameter does not reach the loss)."""
    return list(torch.autograd.grad(loss, list(params), retain_graph=retain_graph, allow_unused=True))


def _add(a: Grads, b: Grads, scale_a: float = 1.0, scale_b: float = 1.0) -> Grads:
    out: Grads = []
    for x, y in zip(a, b):
        if x is None and y is None:
            out.append(None)
        elif y is None:
            out.append(x * scale_a if scale_a != 1.0 else x)
        elif x is None:
            out.append(y * scale_b if scale_b != 1.0 else y)
        else:
            out.append(x * scale_a + y * scale_b if (scale_a, scale_b) != (1.0, 1.0) else x + y)
    return out


def average_over_ranks(
    dist, pieces: List[Grads], params: Sequence[torch.Tensor], loss: torch.Tensor
) -> Tuple[List[Grads], float]:
    """Each list of gradients in ``pieces`` averaged over the ranks (a ``None`` counts as zero and
    becomes one), and the ranks' mean ``loss``, in one all-reduce; unchanged with one rank."""
    if dist is None or not dist.enabled:
        return pieces, float(loss.detach())
    dtype = params[0].dtype
    flat = torch.cat(
        [(g if g is not None else torch.zeros_like(p)).reshape(-1) for piece in pieces for g, p in zip(piece, params)]
        + [loss.detach().reshape(1).to(device=params[0].device, dtype=dtype)]
    )
    dist.all_reduce_sum_(flat).div_(dist.world_size)
    out: List[Grads] = []
    offset = 0
    for _ in pieces:
        piece: Grads = []
        for p in params:
            n = p.numel()
            piece.append(flat[offset : offset + n].view_as(p))
            offset += n
        out.append(piece)
    return out, float(flat[-1])


def minibatch_gradient(
    params: Sequence[torch.nn.Parameter],
    terms: Mapping[str, torch.Tensor],
    total: torch.Tensor,
    *,
    max_norm: float,
    mode: str = "joint",
    aux_max_norm: Optional[float] = None,
    dist=None,
    per_loss: bool = False,
    factors: Optional[Tuple[float, float]] = None,
) -> Tuple[float, Dict[str, float]]:
    """Set ``p.grad`` of ``params`` to the clipped gradient of one minibatch (``zero_grad`` first).

    Args:
        terms: ``"ppo"`` and ``"aux/<name>"`` (weighted, weights > 0 only), see the module doc.
        total: their sum, the tensor whose gradient ``joint`` takes.
        max_norm: ``ppo.max_grad_norm`` (of the whole gradient in ``joint``, of PPO's in ``separate``).
        aux_max_norm: ``separate``: the clip of the auxiliary gradient (``None``: ``max_norm``).
        dist: the trainer's ``Distributed`` (``None``: one process).
        per_loss: also measure each term's gradient norm (one backward pass per auxiliary term).
        factors: ``separate`` only, ``(f_ppo, f_aux)`` measured on an earlier minibatch
            (``loss.aux_clip_every``): one backward pass of ``f_ppo * PPO + f_aux * aux``, whose
            gradient is then clipped to ``max_norm + aux_max_norm`` (the bound the exact mode keeps
            by the triangle inequality); ignored with ``per_loss`` or without auxiliary terms.

    Returns:
        The ranks' mean ``total`` and logs, all before clipping but the factors:
        ``loss/grad_norm`` and ``diag/grad_norm/total`` (the summed gradient's norm),
        ``diag/clip_factor`` (the factor PPO's gradient was scaled by), with auxiliary terms
        ``diag/clip_factor_aux`` (theirs); ``diag/grad_norm/ppo`` and ``diag/grad_norm/aux`` (their
        sum) when known (``separate``, or ``per_loss``) and ``diag/grad_norm/aux/<name>`` with
        ``per_loss``.
    """
    if mode not in GRAD_MODES:
        raise ValueError(f"loss.aux_grad_mode={mode!r} is invalid: valid: {', '.join(GRAD_MODES)}")
    params = list(params)
    aux = [k for k in terms if k != "ppo"]
    logs: Dict[str, float] = {}
    if mode == "separate" and aux and factors is not None and not per_loss:
        f_ppo, f_aux = (float(f) for f in factors)
        scaled = f_ppo * terms["ppo"]
        for k in aux:
            scaled = scaled + f_aux * terms[k]
        scaled.backward()
        loss = dist.average_gradients(params, total) if dist is not None else float(total.detach())
        bound = max_norm + (max_norm if aux_max_norm is None else aux_max_norm)
        logs["diag/grad_norm/scaled"] = float(torch.nn.utils.clip_grad_norm_(params, bound))
        logs["diag/clip_factor"], logs["diag/clip_factor_aux"] = f_ppo, f_aux
        return loss, logs
    if mode == "joint" or not aux:
        total.backward(retain_graph=per_loss and bool(aux))
        each: List[Grads] = []
        if per_loss and aux:
            each = [loss_grads(terms[k], params, retain_graph=i < len(aux) - 1) for i, k in enumerate(aux)]
            each, _ = average_over_ranks(dist, each, params, total)
        loss = dist.average_gradients(params, total) if dist is not None else float(total.detach())
        if per_loss or not aux:  # PPO's = the total minus the auxiliary terms' (before clipping)
            aux_g: Grads = [None] * len(params)
            for g in each:
                aux_g = _add(aux_g, g)
            ppo_g = _add([p.grad for p in params], aux_g, 1.0, -1.0) if aux else [p.grad for p in params]
            logs["diag/grad_norm/ppo"] = grad_norm(ppo_g)
            if aux:
                logs["diag/grad_norm/aux"] = grad_norm(aux_g)
        norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm))
        f_ppo = f_aux = clip_factor(norm, max_norm)
    else:
        ppo_g = loss_grads(terms["ppo"], params, retain_graph=True)
        if per_loss:
            each = [loss_grads(terms[k], params, retain_graph=i < len(aux) - 1) for i, k in enumerate(aux)]
            pieces, loss = average_over_ranks(dist, [ppo_g, *each], params, total)
            ppo_g, each = pieces[0], pieces[1:]
            aux_g = [None] * len(params)
            for g in each:
                aux_g = _add(aux_g, g)
        else:
            each = []
            aux_total = terms[aux[0]]
            for k in aux[1:]:
                aux_total = aux_total + terms[k]
            pieces, loss = average_over_ranks(
                dist, [ppo_g, loss_grads(aux_total, params, retain_graph=False)], params, total
            )
            ppo_g, aux_g = pieces
        n_ppo, n_aux = grad_norm(ppo_g), grad_norm(aux_g)
        norm = grad_norm(_add(ppo_g, aux_g))
        f_ppo = clip_factor(n_ppo, max_norm)
        f_aux = clip_factor(n_aux, max_norm if aux_max_norm is None else aux_max_norm)
        for p, g in zip(params, _add(ppo_g, aux_g, f_ppo, f_aux)):
            p.grad = None if g is None else g.detach()
        logs["diag/grad_norm/ppo"], logs["diag/grad_norm/aux"] = n_ppo, n_aux
    logs["loss/grad_norm"] = logs["diag/grad_norm/total"] = norm
    logs["diag/clip_factor"] = f_ppo
    if aux:
        logs["diag/clip_factor_aux"] = f_aux
    for k, g in zip(aux, each):
        logs[f"diag/grad_norm/{k}"] = grad_norm(g)
    return loss, logs
