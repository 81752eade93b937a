"""A small text tokenizer trained offline on the project's own corpus, with byte fallback.

For CPU-scale models a 49k-token BPE would spend most parameters on embeddings; this one keeps
the pieces the corpus (captions + instruction templates) actually uses. Text is split into
pieces ``" word"``, ``" ,"``, runs of spaces/newlines (GPT-2 style: a piece carries its leading
space), so decoding is concatenation and the round trip is exact. A piece that is not in the
vocabulary is spelled as its UTF-8 bytes (256 byte tokens), so no text is ever lost.

A pretrained model's own tokenizer (``third_party_models``) offers the same interface:
``encode(text, add_bos=None) -> list[int]``, ``decode(ids) -> str``, ``vocab_size``, ``bos_id``,
``eos_id``, ``pad_id``, ``unk_id``, ``special_ids``.
"""

from __future__ import annotations

import collections
import json
import re
from collections.abc import Iterable, Sequence

_PIECE = re.compile(r" ?[A-Za-z]+| ?[0-9]| ?[^\sA-Za-z0-9]|\s+(?!\S)|\s")
SPECIALS = ("<pad>", "<bos>", "<eos>", "<unk>")
NUM_BYTES = 256


def split_pieces(text: str) -> list[str]:
    """Pieces whose concatenation is ``text`` (digits one by one, as Llama tokenizers do)."""
    pieces = _PIECE.findall(text)
    assert "".join(pieces) == text, "piece regex must cover all text"
    return pieces


class TextTokenizer:
    """Word-piece vocabulary over the corpus plus 256 byte tokens.

    Ids: 0..3 specials (pad, bos, eos, unk), 4..259 bytes, then the learned pieces.
    """

    def __init__(self, pieces: Sequence[str]):
        self.pieces = tuple(pieces)
        self._offset = len(SPECIALS) + NUM_BYTES
        self._index = {p: i + self._offset for i, p in enumerate(self.pieces)}
        if len(self._index) != len(self.pieces):
            raise ValueError("text tokenizer: duplicate pieces in the vocabulary")

    pad_id, bos_id, eos_id, unk_id = 0, 1, 2, 3
    add_bos = False  # encode never puts <bos> first unless asked

    @property
    def vocab_size(self) -> int:
        return self._offset + len(self.pieces)

    @property
    def special_ids(self) -> tuple[int, ...]:
        """Ids of the special tokens (pad, bos, eos, unk): never plain text."""
        return tuple(range(len(SPECIALS)))

    @classmethod
    def train(cls, texts: Iterable[str], max_pieces: int = 4000, min_count: int = 1):
        """The ``max_pieces`` most frequent pieces of ``texts`` (ties broken alphabetically)."""
        counts = collections.Counter()
        for t in texts:
            counts.update(split_pieces(t))
        ranked = sorted(
            (p for p, c in counts.items() if c >= min_count), key=lambda p: (-counts[p], p)
        )
        return cls(ranked[:max_pieces])

    def encode(self, text: str, add_bos: bool | None = None) -> list[int]:
        """Text -> ids. add_bos: put ``bos_id`` first (None: ``self.add_bos``, False)."""
        ids = [self.bos_id] if (self.add_bos if add_bos is None else add_bos) else []
        for piece in split_pieces(text):
            i = self._index.get(piece)
            if i is not None:
                ids.append(i)
            else:
                ids.extend(len(SPECIALS) + b for b in piece.encode("utf-8"))
        return ids

    def decode(self, ids: Iterable[int]) -> str:
        out, buf = [], bytearray()
        for i in ids:
            i = int(i)
            if len(SPECIALS) <= i < self._offset:
                buf.append(i - len(SPECIALS))
                continue
            if buf:
                out.append(buf.decode("utf-8", errors="replace"))
                buf = bytearray()
            if i >= self._offset and i < self.vocab_size:
                out.append(self.pieces[i - self._offset])
            elif i in (self.pad_id, self.bos_id, self.eos_id):
                continue
            else:
                out.append("\ufffd")
        if buf:
            out.append(buf.decode("utf-8", errors="replace"))
        return "".join(out)

    def to_json(self) -> str:
        return json.dumps({"kind": "hvla_text_tokenizer", "pieces": list(self.pieces)})

    @classmethod
    def from_json(cls, text: str, *, path: str = "<string>") -> TextTokenizer:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not a text tokenizer file ({e})") from None
        if not isinstance(d, dict) or d.get("kind") != "hvla_text_tokenizer":
            raise ValueError(f"{path}: expected a JSON object with kind 'hvla_text_tokenizer'")
        pieces = d.get("pieces")
        if not isinstance(pieces, list) or not all(isinstance(p, str) for p in pieces):
            raise ValueError(f"{path}: field 'pieces' must be a list of strings")
        return cls(pieces)
