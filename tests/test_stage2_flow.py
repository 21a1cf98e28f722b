"""The TrAssembler network and its Gaussian-mixture flow: shapes of every variant, a loss
that falls when a tiny model overfits a batch, a sampler that is deterministic for a seed
and never touches masked entries."""

import ast
import os

import numpy as np
import pytest
import torch

from freecad_img2cad import program, structure
from img2cad.data import sample
from img2cad.stage2 import TEMPERATURE, encoding, examples, flow, inputs
from img2cad.stage2.model import ImageContext, Mixture, ModelConfig, TrAssembler, cross_attend, minilm_table

from conftest import REPO

VOCAB = program.VOCABULARY["table"]
torch.set_num_threads(1)  # tiny models: threads only add contention on a shared machine


def tiny(variant="full", components=4, part_code_in_rows=False):
    torch.manual_seed(0)
    cfg = ModelConfig("table", variant, width=32, heads=2, row_depth=1, global_depth=1,
                      part_code_in_rows=part_code_in_rows, ffn=32, components=components, vocabulary=VOCAB)
    return TrAssembler(cfg, torch.randn(len(VOCAB), 384))


@pytest.fixture(scope="module")
def batch():
    progs = [sample.draw_program("table", seed)[1] for seed in range(3)]
    rng = np.random.default_rng(0)
    exs = [examples.Example(str(k), rng.integers(0, 255, (128, 128, 3), dtype=np.uint8),
                            encoding.template(structure.structure_of(p)), encoding.encode(p), structure.structure_of(p))
           for k, p in enumerate(progs)]
    st = encoding.Standardiser.fit([(e.template, e.values) for e in exs])
    return examples.batch_of(exs, st, inputs.PixelInputs(128))


@pytest.mark.parametrize("variant", ["full", "flat", "nosem", "regression"])
def test_every_variant_gives_one_mixture_per_row(batch, variant):
    model = tiny(variant)
    B, P, R, A = batch.values.shape
    mix = model(batch, torch.randn(B, P, R, A), torch.rand(B))
    k = 1 if variant == "regression" else 4
    assert mix.means.shape == (B, P, R, k, A) and mix.logits.shape == (B, P, R, k) and mix.log_std.shape == (B,)
    assert torch.isfinite(mix.means).all()


@pytest.mark.parametrize("variant, part_code_in_rows", [("full", False), ("flat", False), ("full", True)])
def test_each_object_attends_to_its_own_image_alone(batch, variant, part_code_in_rows):
    """The image keys are shared by the parts of one object, never across objects of a batch."""
    model = tiny(variant, part_code_in_rows=part_code_in_rows).eval()
    x, t = torch.randn(batch.values.shape), torch.rand(batch.values.shape[0])
    together = model(batch, x, t).means
    for b in range(x.shape[0]):
        alone = examples.Batch(*(v[b:b + 1] for v in batch))
        assert torch.allclose(model(alone, x[b:b + 1], t[b:b + 1]).means, together[b:b + 1], atol=1e-5)


def test_cached_image_keys_give_the_attention_layers_own_result():
    torch.manual_seed(0)
    attn = torch.nn.MultiheadAttention(16, 4, batch_first=True).eval()
    image, queries = torch.randn(2, 9, 16), torch.randn(2, 5, 16)
    context = ImageContext(image)
    expected = attn(queries, image, image, need_weights=False)[0]
    assert torch.allclose(cross_attend(attn, queries, context), expected, atol=1e-6)
    assert context.keys_values(attn) is context.keys_values(attn)  # projected once


@pytest.mark.parametrize("part_code_in_rows", [False, True])
def test_the_row_transformer_knows_the_part_only_with_part_code_in_rows(batch, part_code_in_rows):
    """Its rows' image cross-attention can then depend on the part's label; otherwise the label
    joins at the global stage and the row transformer's output does not depend on it."""
    model = tiny(part_code_in_rows=part_code_in_rows).eval()
    seen = []
    model.rows.register_forward_hook(lambda module, args, out: seen.append(out))
    x, t = torch.randn(batch.values.shape), torch.full((batch.values.shape[0],), 0.5)
    relabelled = batch._replace(labels=(batch.labels + 1) % len(VOCAB))
    model(batch, x, t), model(relabelled, x, t)
    assert torch.allclose(seen[0], seen[1]) != part_code_in_rows
    with pytest.raises(ValueError, match="a flat model's rows always carry their part's code"):
        ModelConfig("table", "flat", part_code_in_rows=True)


def test_masked_inputs_do_not_change_the_output(batch):
    model = tiny().eval()
    x = torch.randn(batch.values.shape)
    noisy = x + torch.where(batch.mask, torch.zeros_like(x), 100.0 * torch.randn(x.shape))
    t = torch.full((x.shape[0],), 0.5)
    assert torch.allclose(model(batch, x, t).means, model(batch, noisy, t).means, atol=1e-5)


def _error_from_pure_noise(model, batch):
    """Mean squared error of the model's x0 estimate at t = 1 (the image and labels alone)."""
    with torch.no_grad():
        B = batch.values.shape[0]
        x = torch.randn(batch.values.shape, generator=torch.Generator().manual_seed(3))
        x = torch.where(batch.mask, x, torch.zeros_like(x))
        t = torch.ones(B)
        mix = model(batch, x, t)
        if model.config.variant == "regression":
            estimate = mix.means[..., 0, :]
        else:
            means, _ = flow.x0_mixture(mix, x, t)
            estimate = flow._mean(means, mix.logits)
        return float((((estimate - batch.values) ** 2) * batch.mask).sum() / batch.mask.sum())


@pytest.mark.parametrize("variant, part_code_in_rows", [("full", False), ("regression", False), ("full", True)])
def test_the_loss_falls_when_a_tiny_model_overfits_a_batch(batch, variant, part_code_in_rows):
    model = tiny(variant, part_code_in_rows=part_code_in_rows)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)

    def fixed_loss():
        with torch.no_grad():
            return float(flow.loss(model, batch, generator=torch.Generator().manual_seed(5)))

    before, error_before = fixed_loss(), _error_from_pure_noise(model, batch)
    for _ in range(100):
        value = flow.loss(model, batch)
        opt.zero_grad()
        value.backward()
        opt.step()
    after, error_after = fixed_loss(), _error_from_pure_noise(model, batch)
    assert after < before - 0.1, (before, after)
    assert error_after < 0.7 * error_before, (error_before, error_after)


@pytest.mark.parametrize("output, at_pure_noise", [("preconditioned", "the mean"), ("velocity", "the noise")])
def test_an_untrained_head_estimates_x0_by_the_output_scaling(batch, output, at_pure_noise):
    """With the head's last layer zeroed, preconditioned output estimates the standardised mean (0)
    from pure noise and the input itself at almost no noise; velocity output copies the noise."""
    torch.manual_seed(0)
    cfg = ModelConfig("table", "full", width=32, heads=2, row_depth=1, global_depth=1, ffn=32, components=4,
                      vocabulary=VOCAB, output=output)
    model = TrAssembler(cfg, torch.randn(len(VOCAB), 384)).eval()
    torch.nn.init.zeros_(model.head[-1].weight)
    torch.nn.init.zeros_(model.head[-1].bias)
    x = torch.where(batch.mask, torch.randn(batch.values.shape), torch.zeros(batch.values.shape))
    B = x.shape[0]

    def estimate(t):
        means, _ = flow.x0_mixture(model(batch, x, torch.full((B,), t)), x, torch.full((B,), t))
        return flow._mean(means, torch.zeros(means.shape[:-1]))

    assert torch.allclose(estimate(1.0), torch.zeros_like(x) if at_pure_noise == "the mean" else x, atol=1e-5)
    assert torch.allclose(estimate(1e-3), x, atol=5e-3 * float(x.abs().max()))


def test_the_transition_loss_is_the_plain_mixture_nll_when_t_low_is_zero(batch, monkeypatch):
    """With TRANS_RATIO = 1 the bridge collapses to x_low = x0: the loss must equal the GM-NLL of x0."""
    model = tiny().eval()
    monkeypatch.setattr(flow, "TRANS_RATIO", 1.0)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        value = float(flow.loss(model, batch, generator=gen))
    gen = torch.Generator().manual_seed(3)
    B = batch.values.shape[0]
    t = flow.shifted(torch.rand(B, generator=gen), flow.SHIFT).clamp(min=flow.MIN_T)
    _ = torch.randn(batch.values.shape, generator=gen)  # x_low's noise (unused: t_low = 0)
    eps = torch.randn(batch.values.shape, generator=gen)
    tv = t.view(-1, 1, 1, 1)
    x_t = torch.where(batch.mask, (1 - tv) * batch.values + tv * eps, torch.zeros_like(eps))
    with torch.no_grad():
        mix = model(batch, x_t, t)
    means, log_std = flow.x0_mixture(mix, x_t, t)
    m = batch.mask[..., None, :].float()
    z = (batch.values[..., None, :] - means) / torch.exp(log_std)
    comp = ((-0.5 * z * z - log_std - 0.5 * np.log(2 * np.pi)) * m).sum(-1) + torch.log_softmax(mix.logits, -1)
    ll = torch.logsumexp(comp, -1) / batch.mask.sum(-1).clamp(min=1)
    assert abs(value - (-ll[batch.mask.any(-1)].mean()).item()) < 1e-4


@pytest.mark.parametrize("order", [1, 2])
def test_sampling_is_deterministic_for_a_seed_and_keeps_masked_entries_at_zero(batch, order):
    model = tiny().eval()
    a = flow.sample(model, batch, steps=4, substeps=2, order=order, seed=7)
    b = flow.sample(model, batch, steps=4, substeps=2, order=order, seed=7)
    c = flow.sample(model, batch, steps=4, substeps=2, order=order, seed=8)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert (a[~batch.mask] == 0).all() and torch.isfinite(a).all()


class _ExactVelocity(torch.nn.Module):
    """A stand-in network whose velocity mixture is known in closed form (no image)."""
    config = ModelConfig("table", "full", vocabulary=VOCAB)

    def conditioning(self, batch):
        return None


def _points_batch(n):
    mask = torch.zeros(n, 1, 1, encoding.ARGS, dtype=torch.bool)
    mask[..., :2] = True
    return examples.Batch(torch.zeros(n, 3, 8, 8), torch.full((n, 1, 1), encoding.LINE), mask,
                          torch.zeros(n, 1, dtype=torch.long), torch.zeros(n, 1, dtype=torch.long),
                          torch.zeros(n, 1, 1, encoding.ARGS))


def test_the_sampler_recovers_a_known_mixture():
    """A 'network' that returns the exact velocity mixture of a two-point data set must send
    noise to one of the two points (checks the grid, substep posteriors and order-2 correction)."""
    points = torch.tensor([[1.5, -0.5], [-1.0, 2.0]])

    class Exact(_ExactVelocity):
        def forward(self, batch, x, t, conditioning=None):
            tt = t.view(-1, 1, 1, 1)
            xs = x[..., :2]
            # posterior over the two points given x_t: N(x_t; (1-t) p, t^2)
            d = ((xs[..., None, :] - (1 - tt[..., None]) * points) ** 2).sum(-1) / (2 * tt * tt)
            means = torch.zeros(*x.shape[:3], 2, x.shape[-1])
            means[..., :2] = (xs[..., None, :] - points) / tt[..., None]  # u = (x_t - x0) / t
            log_std = torch.full((x.shape[0],), -6.0) - torch.log(t)
            return Mixture(means, -d, log_std)

    b = _points_batch(16)
    for order in (1, 2):
        x = flow.sample(Exact(), b, steps=8, substeps=4, order=order, shift=1.0, seed=0)[:, 0, 0, :2]
        nearest = torch.cdist(x, points).min(dim=1).values
        assert nearest.max() < 0.05, nearest


def _gaussian_data_model(centre, spread):
    """A 'network' with the exact velocity distribution of data ~ N(centre, spread² I) in the first dims."""
    full = torch.zeros(encoding.ARGS)
    full[:len(centre)] = centre

    class Exact(_ExactVelocity):
        def forward(self, batch, x, t, conditioning=None):
            tt = t.view(-1, 1, 1, 1)
            precision = 1.0 / spread ** 2 + (1.0 - tt) ** 2 / tt ** 2
            x0_mean = (full / spread ** 2 + (1.0 - tt) * x / tt ** 2) / precision
            means = ((x - x0_mean) / tt)[..., None, :]  # u = (x_t - x0) / t
            log_std = -0.5 * torch.log(precision.view(-1)) - torch.log(t)
            return Mixture(means, torch.zeros(*x.shape[:3], 1), log_std)

    return Exact()


def test_temperature_scales_the_spread_of_the_samples_around_the_same_centre():
    centre, spread = torch.tensor([1.0, -2.0]), 0.8
    model, b = _gaussian_data_model(centre, spread), _points_batch(512)
    for temperature in (1.0, 0.5):
        x = flow.sample(model, b, steps=16, substeps=4, seed=3, temperature=temperature)[:, 0, 0, :2]
        assert torch.allclose(x.mean(0), centre, atol=0.12)
        assert abs(float(x.std(0).mean()) - temperature * spread) < 0.06
    cold = [flow.sample(model, b, steps=16, seed=s, temperature=0.0)[:, 0, 0, :2] for s in (0, 1)]
    assert torch.equal(cold[0], cold[1]) and torch.allclose(cold[0], centre.expand(512, 2), atol=1e-3)
    with pytest.raises(ValueError, match="temperature"):
        flow.sample(model, b, temperature=-0.1)


def test_minilm_label_table_places_related_labels_closer():
    table = minilm_table(("leg", "foot", "top"), "table")
    assert table.shape == (3, 384)
    t = torch.nn.functional.normalize(table, dim=-1)
    assert float(t[0] @ t[1]) > float(t[0] @ t[2]) - 0.2 and float(t[0] @ t[0]) > 0.999


@pytest.mark.parametrize("variant", ["full", "regression"])
def test_on_step_is_called_after_every_step_and_its_exception_stops_the_sampling(batch, variant):
    model = tiny(variant).eval()
    seen = []
    flow.sample(model, batch, steps=5, substeps=2, on_step=lambda i, steps: seen.append((i, steps)))
    assert seen == ([(i, 5) for i in range(5)] if variant == "full" else [(4, 5)])

    class Cancelled(Exception):
        pass

    calls = []

    def cancel(i, steps):
        calls.append(i)
        if i == 1:
            raise Cancelled()

    if variant == "full":
        with pytest.raises(Cancelled):
            flow.sample(model, batch, steps=5, substeps=2, on_step=cancel)
        assert calls == [0, 1]


def test_the_x0_term_adds_a_positive_squared_error_in_proportion_to_its_weight(batch):
    model = tiny("full")

    def value(weight):
        return float(flow.loss(model, batch, generator=torch.Generator().manual_seed(3), x0_weight=weight))

    nll, once, twice = value(0.0), value(1.0), value(2.0)
    assert once - nll > 0  # an untrained model's x0 estimate is off
    assert twice - nll == pytest.approx(2.0 * (once - nll), rel=1e-4)


def test_the_task_panel_starts_at_the_samplers_default_temperature():
    """The panel cannot import the inference side; its Variety default must not drift from it."""
    path = os.path.join(REPO, "freecad_img2cad", "taskpanel.py")
    tree = ast.parse(open(path, encoding="utf-8").read())
    value = next(node.value.value for node in tree.body if isinstance(node, ast.Assign)
                 and any(getattr(t, "id", None) == "DEFAULT_VARIETY" for t in node.targets))
    assert value == TEMPERATURE
