"""The FlowVLA sequence builder: exact token order and loss masks of each mode.

Sequences are rendered as readable strings: specials as ``<boi>``, words as ``w:pick``,
visual codes as ``c3``, FAST tokens as ``a2``, proprio bins as ``p7``; a token that
carries loss gets a ``*`` (``^`` when its weight is lambda != 1).
"""

import pytest

from flowvla_bench.models.flowvla import sequence as S
from flowvla_bench.models.flowvla.config import FlowVLAConfig
from flowvla_bench.models.flowvla.vocab import SPECIALS, Vocabulary, fit_text_tokenizer


@pytest.fixture(scope="module")
def vocab():
    return Vocabulary(fit_text_tokenizer(["pick up the bowl"]), codebook_size=4,
                      fast_vocab_size=5, proprio_bins=8)


def render(vocab, seq):
    words = {i + vocab.text_offset: w for w, i in vocab.text.get_vocab().items()}
    out = []
    for i, w in zip(seq.ids, seq.weights, strict=True):
        if i < len(SPECIALS):
            tok = SPECIALS[i]
        elif i < vocab.visual_offset:
            tok = f"w:{words[i]}"
        elif i < vocab.action_offset:
            tok = f"c{i - vocab.visual_offset}"
        elif i < vocab.proprio_offset:
            tok = f"a{i - vocab.action_offset}"
        else:
            tok = f"p{i - vocab.proprio_offset}"
        out.append(tok + ("" if w == 0 else "*" if w == 1 else "^"))
    return " ".join(out)


L = "<bos> <bot> w:pick w:up w:the w:bowl <eot>"
V0, F0, V1, F1, V2 = [0, 1], [3, 0], [2, 3], [2, 2], [1, 1]
v0 = "<boi> c0 c1 <eoi>"  # the given first frame: never supervised
v1, v2 = "<boi> c2* c3* <eoi>*", "<boi> c1* c1* <eoi>*"
f0, f1 = "<bof> c3* c0* <eof>*", "<bof> c2* c2* <eof>*"
f0_in, f1_in = "<bof> c3 c0 <eof>", "<bof> c2 c2 <eof>"

EXPECTED = {
    "full": f"{L} {v0} {f0} {v1} {f1} {v2}",
    "no_cot": f"{L} {v0} {v1} {v2}",
    "no_flow_loss": f"{L} {v0} {f0_in} {v1} {f1_in} {v2}",
    "grouped": f"{L} {v0} {v1} {v2} {f0} {f1}",
}


def stage1(vocab, mode, **kw):
    cfg = FlowVLAConfig.named("tiny", mode=mode, **kw)
    text = vocab.encode_text("Pick up the bowl", cfg.max_text_tokens)
    return S.stage1(vocab, cfg, text, [V0, V1, V2], [F0, F1])


@pytest.mark.parametrize("mode", list(EXPECTED))
def test_stage1_token_order_and_loss_mask_of_each_mode(vocab, mode):
    seq = stage1(vocab, mode)
    assert render(vocab, seq) == EXPECTED[mode], f"mode {mode}: wrong order or loss mask"
    assert len(seq.kinds) == len(seq.ids)


def test_lambda_weights_frame_tokens_and_not_flow_tokens(vocab):
    seq = stage1(vocab, "full", frame_loss_weight=0.5)
    weights = {S.KINDS[k]: set() for k in set(seq.kinds)}
    for k, w in zip(seq.kinds, seq.weights, strict=True):
        weights[S.KINDS[k]].add(w)
    assert weights["frame"] == {0.0, 0.5}, "v0 has no loss, v1.. have weight lambda"
    assert weights["flow"] == {0.0, 1.0}, "flow body+end weight 1, <bof> 0"
    assert weights["text"] == {0.0} and weights["special"] == {0.0}


def test_stage2_is_interleaved_observations_and_actions_with_loss_on_actions_only(vocab):
    text = vocab.encode_text("pick up the bowl", 24)
    seq = S.stage2(vocab, text, [V0, V1], [[4, 0, 2], [1]])
    assert render(vocab, seq) == (
        f"{L} <boi> c0 c1 <eoi> <boa> a4* a0* a2* <eoa>* <boi> c2 c3 <eoi> <boa> a1* <eoa>*")


def test_stage2_with_wrist_view_and_proprio(vocab):
    text = vocab.encode_text("bowl", 24)
    seq = S.stage2(vocab, text, [V0], [[3]], wrist=[[2, 2]], proprio=[[7, 0]])
    assert render(vocab, seq) == ("<bos> <bot> w:bowl <eot> <boi> c0 c1 <eoi> <boi> c2 c2 <eoi> "
                                  "<bop> p7 p0 <eop> <boa> a3* <eoa>*")


def test_unknown_words_map_to_unk_and_text_is_truncated(vocab):
    ids = vocab.encode_text("pick up the red mug", 4)
    assert len(ids) == 4 and ids[-1] == vocab.text_offset + vocab.text.token_to_id("[UNK]")


def test_bad_inputs_are_refused_with_the_reason(vocab):
    cfg = FlowVLAConfig.named("tiny")
    with pytest.raises(ValueError, match="one flow per keyframe pair"):
        S.stage1(vocab, cfg, [], [V0, V1], [])
    with pytest.raises(ValueError, match=r"visual codes must be in \[0, 4\)"):
        S.stage1(vocab, cfg, [], [V0, [9, 9]], [F0])
    with pytest.raises(ValueError, match="one action chunk per keyframe"):
        S.stage2(vocab, [], [V0, V1], [[1]])
    with pytest.raises(ValueError, match="unknown mode 'cot'; valid: full, no_cot"):
        FlowVLAConfig.named("tiny", mode="cot")


def test_vocabulary_round_trips_through_json(vocab, tmp_path):
    vocab.save(tmp_path / "vocab.json")
    again = Vocabulary.load(tmp_path / "vocab.json")
    assert again.size == vocab.size == len(SPECIALS) + 5 + 4 + 5 + 8
    assert again.encode_text("pick the bowl", 8) == vocab.encode_text("pick the bowl", 8)


def test_text_tokenizer_ignores_how_often_an_instruction_repeats():
    # Stage 2 reading a task from two demo folders (e.g. clean + extra DART demos) must
    # number words as its stage-1 checkpoint did, which read it from one.
    once = ["put the bowl on the plate", "open the top drawer and put the bowl inside",
            "turn on the stove"]
    twice = once + [once[1], once[1]]
    assert fit_text_tokenizer(twice).get_vocab() == fit_text_tokenizer(once).get_vocab()
