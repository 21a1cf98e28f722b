"""Stage 1 structure tokens: round trips, and grammar-constrained decoding that always parses."""
import random

import numpy as np
import pytest
import torch

from freecad_img2cad import program, structure
from img2cad.data import sample
from img2cad.stage1 import model, predictor, tokens

VOCAB = tokens.Vocabulary()
torch.set_num_threads(1)  # tiny models: threads only contend


@pytest.mark.parametrize("category", program.CATEGORIES)
def test_generated_structures_round_trip_through_tokens(category):
    for seed in range(15):
        truth = structure.structure_of(sample.draw_program(category, seed)[1])
        ids = VOCAB.encode(truth)
        assert VOCAB.decode(ids) == truth
        assert VOCAB.text(ids) == structure.to_text(truth)
        g = tokens.Grammar(VOCAB, category)
        for t in ids:
            assert t in g.allowed(), VOCAB.tokens[t]
            g.step(t)
        assert g.done


def test_grammar_refuses_what_would_not_parse():
    g = tokens.Grammar(VOCAB, "table")
    allowed = lambda: {VOCAB.tokens[t] for t in g.allowed()}
    assert allowed() == {tokens.BOS}
    g.step(VOCAB.id(tokens.BOS))
    assert allowed() == {"cat:table"}  # the requested category is forced
    for t in ("cat:table", "sym:none"):
        g.step(VOCAB.id(t))
    assert allowed() == {"label:" + label for label in program.VOCABULARY["table"]}
    for t in ("label:leg", "inst:0", tokens.SOL, "R"):
        g.step(VOCAB.id(t))
    assert "L" not in allowed() and tokens.EOS not in allowed()  # a circle is alone in its loop
    g.step(VOCAB.id("E:symmetric"))
    g.step(VOCAB.id("label:leg"))
    assert "inst:0" not in allowed() and "inst:1" in allowed()  # no duplicate part names
    with pytest.raises(ValueError, match="not allowed"):
        g.step(VOCAB.id("inst:0"))


def test_random_walks_through_the_grammar_parse_and_fit_the_budget():
    rng = random.Random(3)
    for k in range(300):
        limits = tokens.Limits(max_len=rng.choice([9, 20, 80, 512]))
        g = tokens.Grammar(VOCAB, rng.choice([None, *program.CATEGORIES]), limits)
        ids = []
        while not g.done:
            ids.append(rng.choice(g.allowed()))
            g.step(ids[-1])
        assert len(ids) <= limits.max_len
        parsed = VOCAB.decode(ids)
        assert parsed.category in program.CATEGORIES


def test_untrained_model_decodes_always_parse():
    """200 greedy decodes by 20 random models on random images, plus beams: every one parses."""
    cfg = model.ModelConfig(vocab_size=len(VOCAB), image_size=32, width=32, layers=1, heads=2, ffn=64, max_len=160)
    limits = tokens.Limits(max_len=cfg.max_len)
    rng = np.random.default_rng(0)
    texts = set()
    for seed in range(20):
        torch.manual_seed(seed)
        net = model.StructureModel(cfg).eval()
        with torch.no_grad():
            net.head.weight.mul_(20.0)  # peaked choices, so the models differ
        images = model.to_tensor(rng.integers(0, 256, (10, 32, 32, 3), dtype=np.uint8))
        cats = [[None, *program.CATEGORIES][(seed + i) % 4] for i in range(10)]
        for (ids, score), cat in zip(predictor.greedy(net, VOCAB, images, cats, limits), cats):
            assert len(ids) <= cfg.max_len and score < 0
            parsed = structure.parse(VOCAB.text(ids), cat)
            assert cat is None or parsed.category == cat
            texts.add(VOCAB.text(ids))
    assert len(texts) > 20
    ranked = predictor.beam(net, VOCAB, images[:1], None, limits, width=4, n=3)
    assert len(ranked) == 3 and ranked[0][1] >= ranked[1][1] >= ranked[2][1]
    for ids, _ in ranked:
        VOCAB.decode(ids)


def test_the_grammar_stops_at_the_program_formats_total_of_extrusions():
    """Stage 1's own limits allow 48 parts of 8 extrusions; a program may have far fewer in all."""
    def longest(allowed):  # another one-circle extrusion if allowed, else another part, else the end
        for wanted in (tokens.SOL, "R", "E:one_sided"):
            if wanted in allowed:
                return wanted
        return next((t for t in allowed if t.startswith(("label:", "inst:"))), tokens.EOS)

    g = tokens.Grammar(VOCAB, "chair", tokens.Limits(max_len=4096))
    for t in (tokens.BOS, "cat:chair", "sym:none"):
        g.step(VOCAB.id(t))
    extrusions = 0
    while not g.done:
        token = longest([VOCAB.tokens[t] for t in g.allowed()])
        extrusions += token == "E:one_sided"
        g.step(VOCAB.id(token))
    assert extrusions == program.MAX_EXTRUSIONS_TOTAL
