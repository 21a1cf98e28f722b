"""Gaussian-mixture flow matching: the masked GM-NLL transition loss and the GM-ODE sampler.

Convention: x_t = (1 - t)·x0 + t·ε (t = 1 is noise), velocity u = ε − x0. The network gives,
per row, a mixture over u: weights softmax(logits), means μ_k, one std s per sample. Then
p(x0 | x_t) is the mixture with means x_t − t·μ_k and std t·s.

Loss (GMFlow's transition loss): draw t (time-shifted), t_low = t·(1 − TRANS_RATIO); noise x0
to x_low, then x_low to x_t; the mixture over x0 becomes a mixture over x_low through the
Gaussian bridge q(x_low | x_t, x0); the loss is the negative log-likelihood of x_low summed
over predicted entries only, log-sum-exp over components, mean over rows. The shift is part of
the model's config and the sampler uses the same one (the official code trains with 0.5
and samples with 1.0).

Sampler: from the starting noise scaled by a temperature, Euler steps on the shifted noise grid
with substeps; substep 0 uses the mixture's mean, later substeps the closed-form x0 posterior of
the same mixture at the new state (no network call); order 2 moves every mixture mean by the
multistep correction built from the previous step's mixture carried to the current state.
Masked entries stay 0.
"""

import math

import torch

from . import TEMPERATURE

SHIFT = 0.5
TRANS_RATIO = 0.7
MIN_T = 1e-4
LOG_2PI = math.log(2.0 * math.pi)


def shifted(t, shift):
    return shift * t / (1.0 + (shift - 1.0) * t)


def x0_mixture(mix, x, t):
    """(means [B,P,R,K,A], log-std [B,1,1,1,1]) of p(x0 | x_t) from a velocity mixture."""
    tt = t.view(-1, 1, 1, 1, 1)
    return x[..., None, :] - tt * mix.means, mix.log_std.view(-1, 1, 1, 1, 1) + torch.log(tt)


def _row_log_likelihood(target, means, log_std, logits, mask):
    """log Σ_k w_k N(target; mean_k, σ_k² I) over the masked dims of each row: [B, P, R]."""
    m = mask[..., None, :].float()
    z = (target[..., None, :] - means) * torch.exp(-log_std)
    per_dim = -0.5 * z * z - log_std - 0.5 * LOG_2PI
    component = (per_dim * m).sum(-1) + torch.log_softmax(logits, dim=-1)
    return torch.logsumexp(component, dim=-1)


def loss(model, batch, shift=SHIFT, generator=None, x0_weight=0.0):
    """The masked GM-NLL transition loss (regression variant: masked MSE on x0), plus
    `x0_weight` × the masked squared error of the mixture's mean x0 estimate.

    Why the extra term: with the NLL alone the mixture's x0 estimate at high noise — where the
    image has to carry the prediction — learns far slower than a regression head does (on chairs,
    after 2500 steps, the flow model's estimate from pure noise scored CD 0.35 against the
    regression head's 0.17) — probably because low-noise rows with tiny variances dominate the
    gradient (not measured). The squared error gives every noise level the same direct signal; the NLL still shapes the
    mixture around that mean."""
    x0, mask = batch.values, batch.mask
    rows = mask.any(-1)
    B = x0.shape[0]
    dev = x0.device
    if model.config.regression:
        pred = model(batch, torch.zeros_like(x0), torch.zeros(B, device=dev)).means[..., 0, :]
        err = ((pred - x0) ** 2 * mask).sum(-1)
        return err[rows].mean()
    t = shifted(torch.rand(B, device=dev, generator=generator), shift).clamp(min=MIN_T)
    t_low = torch.clamp(torch.minimum((1.0 - TRANS_RATIO) * t, t - MIN_T), min=0.0)
    tv, lv = t.view(-1, 1, 1, 1), t_low.view(-1, 1, 1, 1)
    x_low = (1.0 - lv) * x0 + lv * torch.randn(x0.shape, device=dev, generator=generator)
    a = (1.0 - tv) / (1.0 - lv)
    trans_var = (tv * tv - (a * lv) ** 2).clamp(min=1e-12)
    x_t = a * x_low + trans_var.sqrt() * torch.randn(x0.shape, device=dev, generator=generator)
    x_t = torch.where(mask, x_t, torch.zeros_like(x_t))
    mix = model(batch, x_t, t)
    means0, log_std0 = x0_mixture(mix, x_t, t)
    # bridge q(x_low | x_t, x0) = N(c0·x0 + c1·x_t, v): carry the x0 mixture to x_low
    c0 = (trans_var * (1.0 - lv) / (tv * tv))[..., None, :]
    c1 = (a * lv * lv / (tv * tv))[..., None, :]
    v = (lv * lv * trans_var / (tv * tv))[..., None, :]
    means_low = c0 * means0 + c1 * x_t[..., None, :]
    log_std_low = 0.5 * torch.log(v + c0 * c0 * torch.exp(2.0 * log_std0))
    ll = _row_log_likelihood(x_low, means_low, log_std_low, mix.logits, mask)
    dims = mask.sum(-1).clamp(min=1)
    nll = -(ll / dims)[rows].mean()  # per predicted number, so categories with long rows compare
    if not x0_weight:
        return nll
    err = ((_mean(means0, mix.logits) - x0) ** 2 * mask).sum(-1)
    return nll + x0_weight * err[rows].mean()


def noise_grid(steps, substeps, shift):
    tau = 1.0 - torch.arange(steps * substeps + 1, dtype=torch.float32) / (steps * substeps)
    return shifted(tau, shift)


def _posterior_mean(means, log_std, log_weights, x_old, s_old, x_new, s_new, dims):
    """E[x0 | x_new] for p(x0 | x_old) = the mixture (log_weights: its log-softmaxed logits), by
    multiplying in the likelihood ratio p(x_new | x0) / p(x_old | x0): Gaussian in x0 with
    precision lam and linear term b. One variance per sample, so each component's posterior
    mean is (m_k + var·b) / (1 + var·lam), and its new weight ∝ w_k · N(b/lam; m_k, var + 1/lam)
    over the predicted dims (`dims`: 1 there, 0 elsewhere, [B, P, R, 1, A]; the normalisers are
    the same for every k and cancel). Noise levels are floats: one for the whole batch."""
    lam = ((1.0 - s_new) / s_new) ** 2 - ((1.0 - s_old) / s_old) ** 2  # > 0 for s_new < s_old
    b = ((1.0 - s_new) / s_new ** 2) * x_new - ((1.0 - s_old) / s_old ** 2) * x_old
    var = torch.exp(2.0 * log_std).view(-1, 1, 1, 1)
    gap = (b[..., None, :] * (1.0 / lam) - means) * dims
    w = torch.softmax(log_weights - (gap * gap).sum(-1) / (2.0 * (var + 1.0 / lam)), dim=-1)
    return ((w[..., None] * means).sum(-2) + var * b) / (1.0 + var * lam)


def _mean(means, logits):
    return (torch.softmax(logits, -1)[..., None] * means).sum(-2)


def _guided(guide, estimate, sigma):
    """The guide's correction, computed outside the sampler's inference mode: it takes a gradient."""
    with torch.inference_mode(False):
        return guide(estimate.clone(), sigma.clone())


@torch.inference_mode()
def sample(model, batch, steps=32, substeps=4, order=2, shift=SHIFT, seed=0, guide=None, on_step=None,
           temperature=TEMPERATURE):
    """Standardised x0 samples [B, P, R, A]; deterministic for (inputs, seed). `temperature` scales
    the starting noise: 1 draws from the model's distribution, 0 follows the one ODE path from the
    noise mean (the same program for every seed), values between trade diversity for typicality.
    `guide(x0_hat, sigma)`,
    when given, returns a correction δ of the estimate (or None), applied to the state as (1 − σ)·δ
    (the regression head: once, at σ = 0).
    `on_step(i, steps)` is called after each outer step (once, as the last step, by the one-shot
    regression head); an exception it raises propagates: that is how a caller cancels."""
    mask = batch.mask
    conditioning = model.conditioning(batch)  # the image and structure embeddings, once for all steps
    B = mask.shape[0]
    if model.config.regression:
        pred = model(batch, torch.zeros(mask.shape, device=mask.device), torch.zeros(B, device=mask.device),
                     conditioning).means[..., 0, :]
        if guide is not None:
            delta = _guided(guide, pred, torch.zeros(B, device=mask.device))
            pred = pred if delta is None else pred + delta
        if on_step is not None:
            on_step(steps - 1, steps)
        return torch.where(mask, pred, torch.zeros_like(pred))
    gen = torch.Generator(device="cpu").manual_seed(int(seed))
    if temperature < 0:
        raise ValueError("temperature must be at least 0, not %g" % temperature)
    x = float(temperature) * torch.randn(mask.shape, generator=gen).to(mask.device)
    zeros = torch.zeros_like(x)
    x = torch.where(mask, x, zeros)
    dims = mask[..., None, :].float()
    grid = noise_grid(steps, substeps, shift).tolist()
    previous = None  # (x0 mixture means, log-std, log-weights, state, noise level, step length) of the last step
    for i in range(steps):
        s_step, h = grid[i * substeps], grid[i * substeps] - grid[(i + 1) * substeps]
        sigma = torch.full((B,), s_step, device=mask.device)
        mix = model(batch, x, sigma, conditioning)
        means, log_std = x0_mixture(mix, x, sigma)
        log_weights = torch.log_softmax(mix.logits, dim=-1)
        estimate = _mean(means, mix.logits)
        if order == 2 and previous is not None:
            p_means, p_log_std, p_log_weights, p_x, p_s, p_h = previous
            carried = _posterior_mean(p_means, p_log_std, p_log_weights, p_x, p_s, x, s_step, dims)
            correction = (0.5 * h / p_h) * (estimate - carried)
            means = means + correction[..., None, :]
            estimate = estimate + correction
        previous = (means, log_std, log_weights, x, s_step, h)
        x_step = x
        for j in range(substeps):
            s, s_next = grid[i * substeps + j], grid[i * substeps + j + 1]
            if j > 0:
                estimate = _posterior_mean(means, log_std, log_weights, x_step, s_step, x, s, dims)
            if guide is not None and j == 0:
                delta = _guided(guide, estimate, torch.full((B,), s, device=mask.device))
                if delta is not None:
                    x = x + (1.0 - s) * delta
                    estimate = estimate + delta
            x = torch.where(mask, x + (x - estimate) * ((s_next - s) / s), zeros)
        if on_step is not None:
            on_step(i, steps)
    return x
