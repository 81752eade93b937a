"""The text tokenizer stored in a GGUF file's metadata (byte-level BPE, GPT-2 family).

``tokenizer.ggml.tokens`` / ``merges`` / ``token_type`` and the special ids become a Hugging
Face ``tokenizers`` BPE (runs offline; no file is downloaded). The pre-tokenizer follows
``tokenizer.ggml.pre``: ``"gpt2"`` is GPT-2's regex split; ``"smollm"`` (SmolLM/SmolLM2, also
StarCoder-style vocabularies) first isolates every digit, as llama.cpp and SmolLM2's own
``tokenizer.json`` do. Tokens of type CONTROL (3) or USER_DEFINED (4), e.g. ``<|im_start|>``,
are special: matched whole in the text, never split.

:meth:`TextTokenizer.chat_prompt` writes SmolLM2-Instruct's ChatML prompt, the format of the
file's ``tokenizer.chat_template``, including its default system message when the
conversation starts without one. :meth:`TextTokenizer.with_added_tokens` appends new special
tokens (motion codes, tags) at ids ``vocab_size ...``, matching
:func:`third_party_models.llama_import.extend_vocab`.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from typing import Any

TOKEN_NORMAL, TOKEN_UNKNOWN, TOKEN_CONTROL, TOKEN_USER_DEFINED = 1, 2, 3, 4

_DEFAULT_SYSTEM_RE = re.compile(r"<\|im_start\|>system\n(.*?)<\|im_end\|>", re.S)


def build_backend(
    tokens: Sequence[str],
    merges: Sequence[str],
    token_types: Sequence[int] | None = None,
    pre: str = "gpt2",
) -> Any:
    """A ``tokenizers.Tokenizer`` for a GGUF-style byte-level BPE vocabulary.

    tokens: the vocabulary in id order (byte-level symbols, e.g. 'Ġthe').
    merges: 'left right' strings in priority order.
    token_types: GGUF token types per id (CONTROL / USER_DEFINED tokens become special).
    pre: GGUF ``tokenizer.ggml.pre``: 'gpt2' or 'smollm' (digits split individually first).
    """
    from tokenizers import AddedToken, Tokenizer, decoders, models, pre_tokenizers

    vocab = {tok: i for i, tok in enumerate(tokens)}
    if len(vocab) != len(tokens):
        raise ValueError("tokenizer: the GGUF token list has duplicates")
    pairs = [tuple(m.split(" ", 1)) for m in merges]
    backend = Tokenizer(models.BPE(vocab=vocab, merges=pairs, fuse_unk=False))
    byte_level = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    if pre in ("smollm", "starcoder", "refact", "codeshell"):
        backend.pre_tokenizer = pre_tokenizers.Sequence(
            [pre_tokenizers.Digits(individual_digits=True), byte_level]
        )
    elif pre in ("gpt2", "default", None):
        backend.pre_tokenizer = byte_level
    else:
        raise ValueError(f"tokenizer: GGUF tokenizer.ggml.pre {pre!r} is not implemented")
    backend.decoder = decoders.ByteLevel()
    special = [
        AddedToken(tokens[i], special=True, normalized=False)
        for i, t in enumerate(token_types or ())
        if t in (TOKEN_CONTROL, TOKEN_USER_DEFINED)
    ]
    backend.add_special_tokens(special)
    return backend


@dataclasses.dataclass(frozen=True)
class TextTokenizer:
    """Byte-level BPE text tokenizer with special ids and the ChatML chat format.

    backend: the ``tokenizers.Tokenizer``; bos_id/eos_id/pad_id: special ids (or None);
    default_system: system message inserted when a chat starts without one (None: none).
    """

    backend: Any
    bos_id: int | None
    eos_id: int | None
    pad_id: int | None = None
    default_system: str | None = None
    add_bos: bool = False

    @property
    def vocab_size(self) -> int:
        return self.backend.get_vocab_size(with_added_tokens=True)

    def encode(self, text: str, add_bos: bool | None = None) -> list[int]:
        """Text -> ids; special tokens written in the text (e.g. '<|im_end|>') become their id."""
        ids = self.backend.encode(text, add_special_tokens=False).ids
        if (self.add_bos if add_bos is None else add_bos) and self.bos_id is not None:
            ids = [self.bos_id, *ids]
        return ids

    def decode(self, ids: Sequence[int], skip_special: bool = False) -> str:
        """Ids -> text (byte-level: any id sequence of whole characters decodes exactly)."""
        return self.backend.decode([int(i) for i in ids], skip_special_tokens=skip_special)

    def token_to_id(self, token: str) -> int | None:
        return self.backend.token_to_id(token)

    def id_to_token(self, i: int) -> str | None:
        return self.backend.id_to_token(int(i))

    def chat_prompt(
        self,
        messages: str | Sequence[Mapping[str, str]],
        add_generation_prompt: bool = True,
    ) -> str:
        """ChatML text: ``<|im_start|>{role}\\n{content}<|im_end|>\\n`` per message, then
        ``<|im_start|>assistant\\n``. A plain string is one user message."""
        if isinstance(messages, str):
            messages = [{"role": "user", "content": messages}]
        parts = []
        if messages and messages[0]["role"] != "system" and self.default_system is not None:
            parts.append(f"<|im_start|>system\n{self.default_system}<|im_end|>\n")
        for m in messages:
            parts.append(f"<|im_start|>{m['role']}\n{m['content']}<|im_end|>\n")
        if add_generation_prompt:
            parts.append("<|im_start|>assistant\n")
        return "".join(parts)

    def with_added_tokens(self, new_tokens: Sequence[str]) -> TextTokenizer:
        """A copy with ``new_tokens`` appended as special tokens at ids vocab_size, +1, ...

        Raises ValueError if one exists already (its id would not be the appended one)."""
        from tokenizers import AddedToken, Tokenizer

        clash = [t for t in new_tokens if self.backend.token_to_id(t) is not None]
        if clash or len(set(new_tokens)) != len(new_tokens):
            raise ValueError(f"with_added_tokens: already in the vocabulary or repeated: {clash}")
        backend = Tokenizer.from_str(self.backend.to_str())
        start = self.vocab_size
        backend.add_special_tokens(
            [AddedToken(t, special=True, normalized=False) for t in new_tokens]
        )
        for i, t in enumerate(new_tokens):
            if backend.token_to_id(t) != start + i:
                raise ValueError(f"with_added_tokens: {t!r} got id {backend.token_to_id(t)}")
        return dataclasses.replace(self, backend=backend)


def tokenizer_from_gguf_metadata(meta: Mapping[str, Any]) -> TextTokenizer:
    """A TextTokenizer from GGUF metadata (as :func:`llama_import.read_gguf` returns)."""
    model = meta.get("tokenizer.ggml.model")
    if model != "gpt2":
        raise ValueError(
            f"GGUF tokenizer.ggml.model {model!r}: only byte-level BPE ('gpt2') is implemented"
        )
    backend = build_backend(
        list(meta["tokenizer.ggml.tokens"]),
        list(meta["tokenizer.ggml.merges"]),
        list(meta.get("tokenizer.ggml.token_type", ())),
        meta.get("tokenizer.ggml.pre", "gpt2"),
    )
    template = meta.get("tokenizer.chat_template") or ""
    found = _DEFAULT_SYSTEM_RE.search(template)
    opt = lambda k: None if meta.get(k) is None else int(meta[k])  # noqa: E731
    return TextTokenizer(
        backend=backend,
        bos_id=opt("tokenizer.ggml.bos_token_id"),
        eos_id=opt("tokenizer.ggml.eos_token_id"),
        pad_id=opt("tokenizer.ggml.padding_token_id"),
        default_system=found.group(1) if found else None,
        add_bos=bool(meta.get("tokenizer.ggml.add_bos_token", False)),
    )


def load_gguf_tokenizer(path: str) -> TextTokenizer:
    """The text tokenizer of a GGUF file."""
    from third_party_models.llama_import import read_gguf

    return tokenizer_from_gguf_metadata(read_gguf(path, tensors=False)[0])
