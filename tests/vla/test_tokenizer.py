import numpy as np
import pytest

from hexjax.errors import ConfigError
from hexjax.vla import ByteTokenizer
from hexjax.vla.tokenizer import BOS_ID, EOS_ID, PAD_ID


def test_encode_hand_checked():
    tokens, mask = ByteTokenizer(max_len=6).encode(["ab", "é"])
    # 'a' = 97 -> 100, 'b' -> 101; 'é' is two UTF-8 bytes 0xC3 0xA9 -> 198, 172
    assert tokens.tolist() == [
        [BOS_ID, 100, 101, EOS_ID, PAD_ID, PAD_ID],
        [BOS_ID, 198, 172, EOS_ID, PAD_ID, PAD_ID],
    ]
    assert mask.tolist() == [[True] * 4 + [False] * 2] * 2
    assert tokens.dtype == np.int32 and mask.dtype == bool


def test_round_trip_and_truncation():
    tok = ByteTokenizer(max_len=8)
    tokens, mask = tok.encode(["pour the water", "go"])
    assert tok.decode(tokens) == ["pour t", "go"]  # 8 = begin + 6 bytes + end
    assert tokens[0, -1] == EOS_ID and mask[0].all()
    assert tokens.max() < ByteTokenizer.vocab_size == 259


def test_too_short_is_refused():
    with pytest.raises(ConfigError):
        ByteTokenizer(max_len=1)
