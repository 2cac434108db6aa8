"""The codec's precomputed specs: per signal and per message, everything the hot paths need, and the
payload pack/unpack written out per frame.

A :class:`MsgSpec` is built once per cantools message (:func:`message_spec`) on the message's
:func:`~can_bus.layout.frame_layout`: the frame dataclass's fields, their signals' raw ranges and scales,
struct layouts for the payload, and ``pack_fields`` / ``unpack_fields`` generated (``exec``) for the frame's
fields -- the same checks, formulas and errors as :meth:`SigSpec.to_raw` / :meth:`SigSpec.to_physical` and as
the plain loop over the fields (``_field_values_loop``), which decodes the frames without a dataclass.  The tests
hold both fast paths to cantools' own encode and decode (tests/test_hil_speedpaths.py).
:class:`~can_bus.codec.Codec` is the public entry point.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from can_bus.frames import FRAME_TYPES, CtrlMode
from can_bus.layout import (
    SignalKind,
    decimal_divisor,
    format_number,
    frame_layout,
    range_text,
    raw_limits,
    raw_range,
)
from suspension_core.errors import SignalRangeError

__all__ = ["SigSpec", "MsgSpec", "message_spec"]

#: CtrlMode by value (a list index instead of the enum's call)
_MODES = tuple(CtrlMode(v) for v in range(max(CtrlMode) + 1))

_NUMBER_TYPES = (int, float, np.integer, np.floating)
#: field kinds of the frame dataclasses (how a raw integer becomes the attribute: :class:`~can_bus.layout.SignalKind`)
_K_FLOAT, _K_INT, _K_BOOL, _K_MODE = (int(k) for k in (SignalKind.FLOAT, SignalKind.INT, SignalKind.BOOL,
                                                       SignalKind.MODE))


class SigSpec:
    """Everything the hot path needs about one signal (E2E signals included), computed once from the cantools
    signal with the conversion rules of :mod:`can_bus.layout`."""

    __slots__ = ("sig", "name", "start", "length", "mask", "signed", "signbit", "lo", "hi", "minimum", "maximum",
                 "scale", "offset", "unit", "rng", "identity", "div")

    def __init__(self, sig: Any) -> None:
        self.sig = sig
        self.name = sig.name
        self.start = sig.start
        self.length = sig.length
        self.mask = (1 << sig.length) - 1
        self.signed = bool(sig.is_signed)
        self.signbit = 1 << (sig.length - 1)
        self.minimum, self.maximum, self.scale, self.offset = sig.minimum, sig.maximum, sig.scale, sig.offset
        self.unit = f" {sig.unit}" if sig.unit else ""
        self.rng = range_text(sig)
        self.lo, self.hi = raw_range(sig)
        self.identity = sig.scale == 1 and sig.offset == 0
        self.div: int | None = decimal_divisor(sig)

    def to_physical(self, raw: int) -> Any:
        """Same result as :func:`can_bus.layout.raw_to_physical`."""
        if self.identity:
            return raw
        if self.div is not None:
            return raw / self.div + self.offset
        return raw * self.scale + self.offset

    def to_raw(self, frame: str, value: Any) -> int:
        """Same checks, messages and result as :func:`can_bus.layout.physical_to_raw`."""
        if isinstance(value, (bool, np.bool_)):
            value = int(value)
        if not isinstance(value, _NUMBER_TYPES):
            raise SignalRangeError(f"{frame}.{self.name} = {value!r}: expected a number in {self.rng}")
        v = float(value)
        if not math.isfinite(v) or not self.minimum <= v <= self.maximum:
            raise SignalRangeError(f"{frame}.{self.name} = {format_number(v)}{self.unit}: outside the signal range "
                                   f"{self.rng}")
        if self.identity:
            if v != int(v):
                raise SignalRangeError(f"{frame}.{self.name} = {format_number(v)}: expected an integer in {self.rng}")
            raw = int(v)
        else:
            raw = round((v - self.offset) / self.scale)
        if not self.lo <= raw <= self.hi:  # pragma: no cover - a value in [minimum, maximum] rounds into range
            raise SignalRangeError(f"{frame}.{self.name} = {format_number(v)}{self.unit}: raw {raw} outside "
                                   f"[{self.lo}, {self.hi}]")
        return raw


class MsgSpec:
    """Per-message precomputation: signals, raw ranges, field mapping (from :func:`~can_bus.layout.frame_layout`)
    and bit layout, with the payload pack/unpack written out for the frame's fields."""

    __slots__ = ("msg", "name", "frame_id", "length", "all", "data", "data_names", "n_data", "fields", "cls",
                 "simple", "msg_kwargs", "msg_args", "names", "enc_plan", "enc_fast", "enc_values", "raw_plan",
                 "dec_plan", "check_plan", "unpack_plan", "unpack_struct", "unpack_order", "unpack_table",
                 "unpack_bits_at", "pack_struct", "pack_order", "pack_fields", "unpack_fields")

    def __init__(self, msg: Any) -> None:
        self.msg = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.all = tuple(SigSpec(s) for s in msg.signals)
        self.data = self.all[2:]
        self.data_names = frozenset(s.name for s in self.data)
        self.n_data = len(self.data)
        by_name = {s.name: s for s in self.all}
        #: the frame's dataclass (None: a frame without one); Any: called only where the frame has one
        self.cls: Any = FRAME_TYPES.get(msg.name)
        layout = frame_layout(msg)
        #: (field, signal spec, kind) of the frame dataclass's fields, in field order (none without a dataclass)
        self.fields: tuple[tuple[str, SigSpec, int], ...] = tuple(
            (sl.field, by_name[sl.signal], int(sl.kind)) for sl in layout.signals)
        #: plain little-endian integer signals, no multiplexing: pack/unpack as one little-endian integer
        self.simple = layout.simple
        self.msg_kwargs = dict(arbitration_id=msg.frame_id, is_extended_id=msg.is_extended_frame, is_fd=bool(msg.is_fd),
                               bitrate_switch=layout.brs)
        self.msg_args = (self.msg_kwargs["arbitration_id"], self.msg_kwargs["is_extended_id"], self.msg_kwargs["is_fd"],
                         self.msg_kwargs["bitrate_switch"])
        # flat tuples for the hot paths (one tuple unpack per signal instead of attribute look-ups)
        self.names = tuple(s.name for s in self.all)
        index = {s.name: i for i, s in enumerate(self.all)}
        #: encode: (spec, fast float path?, fast int path?, min, max, offset, scale, lo, hi, mask, start) per
        #: field, and the fields' values of a frame in one call
        self.enc_plan = tuple((s, not s.identity, s.identity, s.minimum, s.maximum, s.offset, s.scale, s.lo, s.hi,
                               s.mask, s.start) for _fname, s, _kind in self.fields)
        names_ = [fname for fname, _s, _kind in self.fields]
        self.enc_values: Callable[[Any], Any]
        if len(names_) > 1:
            self.enc_values = operator.attrgetter(*names_)
        elif names_:
            getter = operator.attrgetter(names_[0])
            self.enc_values = lambda v: (getter(v),)
        else:
            self.enc_values = lambda v: ()
        #: pack_values: (spec, scaled?, min, max, offset, scale, lo, hi) per field (the short paths of pack_value)
        self.enc_fast = tuple((s, not s.identity, s.minimum, s.maximum, s.offset, s.scale, s.lo, s.hi)
                              for _fname, s, _kind in self.fields)
        #: encode_raw: (signal, lo, hi, mask, start) of the data signals
        self.raw_plan = tuple((s.name, s.lo, s.hi, s.mask, s.start) for s in self.data)
        #: decode: (index in the signals, spec, kind, range check?, lo, hi, identity, divisor, offset, scale)
        #: per field; the range check is skipped where [lo, hi] is the whole raw range of the signal
        self.dec_plan = tuple((index[s.name], s, kind, (s.lo, s.hi) != raw_limits(s.sig), s.lo, s.hi, s.identity,
                               s.div, s.offset, s.scale) for _fname, s, kind in self.fields)
        self.check_plan = tuple(e for e in self.dec_plan if e[3])
        self._plan_unpack()
        self.pack_fields: Any = self._compile_pack() if self.simple else None   # compiled: simple frames only
        self.unpack_fields = self._compile_fields() if self.cls is not None else self._field_values_loop

    def _plan_unpack(self) -> None:
        """Struct layouts for the hot paths (payloads of plain little-endian integer signals).

        unpack: the byte-aligned 8/16/32/64-bit signals are fields of one :class:`struct.Struct`;
        the others (a few bits) must share one byte, which is a field of the struct too and indexes
        a 256-entry table of their values; ``unpack_order`` puts everything back in DBC order.  Any
        other layout unpacks with shifts of ``int.from_bytes`` (``unpack_plan``).

        pack (:meth:`pack_value`): one struct when every data field is byte-aligned (the E2E bytes
        are left 0 for the sender).
        """
        codes = {8: "b", 16: "h", 32: "i", 64: "q"}
        self.unpack_plan: tuple[tuple[int, int, int, int], ...] = tuple(
            (s.start, s.mask, s.signbit if s.signed else 0, s.mask + 1) for s in self.all)
        # set below for the layouts that have them (None: the slower paths); Any: used only where set
        self.unpack_struct: Any = None
        self.unpack_order: Any = None
        self.unpack_table: Any = None
        self.unpack_bits_at = -1
        self.pack_struct: Any = None
        self.pack_order: Any = None
        if not self.simple:
            return
        aligned = [i for i, s in enumerate(self.all) if s.start % 8 == 0 and s.length in codes]
        other = [i for i in range(len(self.all)) if i not in aligned]

        def code(s: SigSpec) -> str:
            return codes[s.length] if s.signed else codes[s.length].upper()

        # struct fields (first byte, code, what): "what" is a signal index or -1 for the shared byte
        fields = [(self.all[i].start // 8, code(self.all[i]), i) for i in aligned]
        if other:
            first = {self.all[i].start // 8 for i in other}
            last = {(self.all[i].start + self.all[i].length - 1) // 8 for i in other}
            if len(first | last) != 1:
                return
            byte = first.pop()
            fields.append((byte, "B", -1))
        fields.sort()
        fmt, pos = "<", 0
        for b, c, _i in fields:
            fmt += "x" * (b - pos) + c
            pos = b + struct.calcsize("<" + c)
        self.unpack_struct = struct.Struct(fmt + "x" * (self.length - pos))
        where = {i: k for k, (_b, _c, i) in enumerate(fields)}     # signal -> index in the unpacked tuple
        if other:
            self.unpack_bits_at = where[-1]
            shift = 8 * byte
            table = []
            for w in range(256):
                n = w << shift
                vals = []
                for start, mask, signbit, mod in (self.unpack_plan[i] for i in other):
                    v = (n >> start) & mask
                    vals.append(v - mod if v & signbit else v)
                table.append(tuple(vals))
            self.unpack_table = tuple(table)
            for j, i in enumerate(other):
                where[i] = len(fields) + j
        inverse = [where[i] for i in range(len(self.all))]
        self.unpack_order = operator.itemgetter(*inverse) if len(inverse) > 1 else (lambda v: (v[inverse[0]],))
        # packing: one struct when every field's signal is aligned (the E2E bytes are left 0)
        field_sigs = [self.all.index(s) for _f, s, _k in self.fields]
        if len(field_sigs) > 1 and all(i in aligned for i in field_sigs):
            by_start = sorted(range(len(field_sigs)), key=lambda j: self.all[field_sigs[j]].start)
            fmt, pos = "<", 0
            for j in by_start:
                s = self.all[field_sigs[j]]
                fmt += "x" * (s.start // 8 - pos) + code(s)
                pos = s.start // 8 + s.length // 8
            self.pack_struct = struct.Struct(fmt + "x" * (self.length - pos))
            self.pack_order = operator.itemgetter(*by_start)

    def _compile_pack(self) -> Callable[[Sequence[Any]], bytes]:
        """:meth:`pack_values` of a simple frame written out for its fields (no loop, no per-field tuple):
        the same short paths, formulas, fall-backs to :meth:`SigSpec.to_raw` and payload.

        The constants are bound as default arguments (fast locals); an offset of exactly 0 is not
        subtracted (``v - 0 == v`` for every finite float, -0.0 included).
        """
        n = len(self.enc_fast)
        env: dict[str, Any] = {"_frame": self.name, "_round": round, "_float": float, "_int": int, "_bool": bool}
        body = [f"    if len(values) != {n}:", "        return _slow(values)"]
        if n:
            body.append("    " + "".join(f"v{i}, " for i in range(n)) + "= values")
        for i, (s, scaled, mn, mx, off, sc, lo, hi) in enumerate(self.enc_fast):
            env.update({f"_s{i}": s.to_raw, f"_mn{i}": mn, f"_mx{i}": mx, f"_off{i}": off, f"_sc{i}": sc,
                        f"_lo{i}": lo, f"_hi{i}": hi})
            v = f"v{i}"
            if scaled:
                num = v if (type(off) in (int, float) and off == 0) else f"({v} - _off{i})"
                body += [f"    if type({v}) is _float and _mn{i} <= {v} <= _mx{i}:",
                         f"        r{i} = _round({num} / _sc{i})",
                         f"        if not _lo{i} <= r{i} <= _hi{i}:",
                         f"            r{i} = _s{i}(_frame, {v})",
                         "    else:",
                         f"        r{i} = _s{i}(_frame, {v})"]
            else:
                body += [f"    if (type({v}) is _int or type({v}) is _bool) and _mn{i} <= {v} <= _mx{i}:",
                         f"        r{i} = _int({v})",
                         "    else:",
                         f"        r{i} = _s{i}(_frame, {v})"]
        if self.pack_struct is not None:
            order = self.pack_order(list(range(n)))
            env["_pack"] = self.pack_struct.pack
            body.append("    return _pack(" + ", ".join(f"r{j}" for j in order) + ")")
        else:
            terms = [f"((r{i} & {e[9]}) << {e[10]})" for i, e in enumerate(self.enc_plan)] or ["0"]
            body.append(f"    return ({' | '.join(terms)}).to_bytes({self.length}, 'little')")
        env["_slow"] = lambda values: self.pack_value(self.cls(*values))
        args = "".join(f", {k}={k}" for k in env)
        src = f"def pack_fields(values{args}):\n" + "\n".join(body) + "\n"
        ns: dict[str, Any] = {}
        exec(compile(src, f"<pack_fields {self.name}>", "exec"), env, ns)   # our own source
        return ns["pack_fields"]

    def pack(self, full: Mapping[str, int]) -> bytes:
        """Raw integers of every signal -> payload (as ``msg.encode(scaling=False, padding=False, strict=False)``)."""
        if not self.simple:
            return bytes(self.msg.encode(full, scaling=False, padding=False, strict=False))
        n = 0
        for s in self.all:
            n |= (full[s.name] & s.mask) << s.start
        return n.to_bytes(self.length, "little")

    def pack_value(self, value: Any) -> bytes:
        """Physical frame -> payload with Crc and Counter 0 (the checks, messages and raw integers of
        :meth:`raw_from_value`, then :meth:`pack`): :meth:`pack_values` of its field values."""
        if not self.simple:
            full: dict[str, int] = {"Crc": 0, "Counter": 0}
            full.update(self.raw_from_value(value))
            return self.pack(full)
        return self.pack_values(self.enc_values(value))

    def pack_values(self, values: Sequence[Any]) -> bytes:
        """The field values of a frame (in :attr:`fields` order) -> payload with Crc and Counter 0:
        :meth:`pack_value` of ``cls(*values)``, without the dataclass.

        Plain floats of scaled signals and plain ints/bools of unscaled ones take a short path with the
        same formula as :meth:`SigSpec.to_raw`; anything else (numpy scalars, enums, out-of-range or
        non-finite values) goes through :meth:`SigSpec.to_raw` itself (same errors and messages).
        """
        if not self.simple:
            return self.pack_value(self.cls(*values))
        return self.pack_fields(values)

    def unpack_values(self, data: bytes) -> tuple[int, ...]:
        """Payload -> raw integer of every signal, in :attr:`names` order (as ``msg.decode(scaling=False)``)."""
        if not self.simple:
            vals = self.msg.decode(data, decode_choices=False, scaling=False)
            return tuple(int(vals[s.name]) for s in self.all)
        if self.unpack_order is not None:
            vals = self.unpack_struct.unpack(data)
            if self.unpack_table is not None:
                vals += self.unpack_table[vals[self.unpack_bits_at]]
            return self.unpack_order(vals)
        n = int.from_bytes(data, "little")
        out = []
        for start, mask, signbit, mod in self.unpack_plan:
            v = (n >> start) & mask
            if v & signbit:
                v -= mod
            out.append(v)
        return tuple(out)

    def unpack(self, data: bytes) -> tuple[tuple[str, int], ...]:
        """Payload -> (signal name, raw integer) of every signal (as ``msg.decode(scaling=False)``)."""
        return tuple(zip(self.names, self.unpack_values(data)))

    def check_values(self, vals: Sequence[int]) -> None:
        """Raise :class:`SignalRangeError` (as :meth:`value_from_raw`) for a raw value outside its range."""
        for i, s, _kind, _chk, lo, hi, *_ in self.check_plan:
            r = vals[i]
            if not lo <= r <= hi:
                raise SignalRangeError(f"{self.name}.{s.name} = {format_number(s.to_physical(r))}{s.unit} "
                                       f"(raw {r}): outside the signal range {s.rng}")

    def value_from_values(self, vals: Sequence[int]) -> Any:
        """:meth:`value_from_raw` of the raw integers ``vals`` in :attr:`names` order (same checks and result)."""
        return self.cls(*self.field_values(vals))

    def field_values(self, vals: Sequence[int]) -> list[Any]:
        """The field values (in :attr:`fields` order) of :meth:`value_from_values`, without the dataclass."""
        return self.unpack_fields(vals)

    def _compile_fields(self) -> Callable[[Sequence[int]], list[Any]]:
        """:meth:`field_values` written out for the frame's fields (no loop, no per-field tuple): the same
        range checks, error, formulas and values as :meth:`_field_values_loop`."""
        env: dict[str, Any] = {"_float": float, "_bool": bool, "_modes": _MODES, "_n_modes": len(_MODES),
                               "_mode": CtrlMode, "_error": self._range_error}
        body = []
        for j, (i, s, kind, chk, lo, hi, ident, div, off, sc) in enumerate(self.dec_plan):
            env.update({f"_s{j}": s, f"_lo{j}": lo, f"_hi{j}": hi, f"_div{j}": div, f"_off{j}": off, f"_sc{j}": sc})
            body.append(f"    r{j} = vals[{int(i)}]")
            if chk:
                body += [f"    if not _lo{j} <= r{j} <= _hi{j}:", f"        raise _error(_s{j}, r{j})"]
            if kind == _K_FLOAT:   # float(s.to_physical(r))
                expr = (f"r{j}" if ident else f"r{j} / _div{j} + _off{j}" if div is not None
                        else f"r{j} * _sc{j} + _off{j}")
                body.append(f"    a{j} = _float({expr})")
            elif kind == _K_INT:
                body.append(f"    a{j} = r{j}")
            elif kind == _K_MODE:
                body.append(f"    a{j} = _modes[r{j}] if 0 <= r{j} < _n_modes else _mode(r{j})")
            else:
                body.append(f"    a{j} = _bool(r{j})")
        body.append("    return [" + ", ".join(f"a{j}" for j in range(len(self.dec_plan))) + "]")
        args = "".join(f", {k}={k}" for k in env)
        src = f"def unpack_fields(vals{args}):\n" + "\n".join(body) + "\n"
        ns: dict[str, Any] = {}
        exec(compile(src, f"<unpack_fields {self.name}>", "exec"), env, ns)   # our own source
        return ns["unpack_fields"]

    def _range_error(self, s: SigSpec, r: int) -> SignalRangeError:
        return SignalRangeError(f"{self.name}.{s.name} = {format_number(s.to_physical(r))}{s.unit} (raw {r}): outside "
                                f"the signal range {s.rng}")

    def _field_values_loop(self, vals: Sequence[int]) -> list[Any]:
        """:meth:`field_values` as a loop over the fields (the reference of :meth:`_compile_fields`)."""
        args: list[Any] = []
        append = args.append
        for i, s, kind, chk, lo, hi, ident, div, off, sc in self.dec_plan:
            r = vals[i]
            if chk and not lo <= r <= hi:
                raise SignalRangeError(f"{self.name}.{s.name} = {format_number(s.to_physical(r))}{s.unit} "
                                       f"(raw {r}): outside the signal range {s.rng}")
            if kind == _K_FLOAT:   # float(s.to_physical(r))
                append(float(r if ident else (r / div + off if div is not None else r * sc + off)))
            elif kind == _K_INT:
                append(r)
            elif kind == _K_MODE:
                append(_MODES[r] if 0 <= r < len(_MODES) else CtrlMode(r))
            else:
                append(bool(r))
        return args

    def value_from_raw(self, raw: Mapping[str, int]) -> Any:
        """Same checks, messages and result as :func:`can_bus.codec.from_raw`."""
        name = self.name
        args = []
        for _fname, s, kind in self.fields:
            r = int(raw[s.name])
            if not s.lo <= r <= s.hi:
                raise SignalRangeError(f"{name}.{s.name} = {format_number(s.to_physical(r))}{s.unit} (raw {r}): "
                                       f"outside the signal range {s.rng}")
            if kind == _K_FLOAT:
                args.append(float(s.to_physical(r)))
            elif kind == _K_INT:
                args.append(r)
            elif kind == _K_MODE:
                args.append(CtrlMode(r))
            else:
                args.append(bool(r))
        return self.cls(*args)

    def raw_from_value(self, value: Any) -> dict[str, int]:
        """Same checks, messages and result as :func:`can_bus.codec.to_raw`."""
        frame = value.FRAME
        return {s.name: s.to_raw(frame, getattr(value, fname)) for fname, s, _kind in self.fields}


#: id(message) -> (message, spec); the message is kept so that its id cannot be reused
_SPECS: dict[int, tuple[Any, MsgSpec]] = {}


def message_spec(msg: Any) -> MsgSpec:
    """The :class:`MsgSpec` of the cantools message ``msg``, built once per message object."""
    hit = _SPECS.get(id(msg))
    if hit is not None and hit[0] is msg:
        return hit[1]
    sp = MsgSpec(msg)
    _SPECS[id(msg)] = (msg, sp)
    return sp
