"""The firmware's checks: frames read with the receiver's checks (the header of a value-checked frame
is trusted), CONFIG against what the drives can do, planned segments against CONFIG."""

from __future__ import annotations

import numpy as np
from cobs import cobs

from envs.robot import params as P
from envs.robot.trapezoid import Segment
from policies.deploy import protocol as p
from policies.deploy.emulator.config import LIMIT_RTOL, POS_ATOL


class FrameReader:
    """Splits the byte stream at delimiters and decodes each chunk with protocol.Decoder, so that the
    failed check of every dropped frame is known (bad_value frames have a trusted header)."""

    def __init__(self) -> None:
        self.decoder = p.Decoder()
        self._buf = bytearray()

    @property
    def stats(self) -> dict[str, int]:
        """The decoder's counters: good frames, and the dropped ones by the check they failed."""
        return self.decoder.stats

    def feed(self, data: bytes) -> list[p.Frame | tuple[int, int]]:
        """Good frames, and (seq, type) of frames that failed only the value check (check 8)."""
        out: list[p.Frame | tuple[int, int]] = []
        self._buf += data
        while (i := self._buf.find(0)) >= 0:
            chunk = bytes(self._buf[: i + 1])
            del self._buf[: i + 1]
            before = self.decoder.stats["bad_value"]
            frames = self.decoder.feed(chunk)
            out.extend(frames)
            if self.decoder.stats["bad_value"] > before:
                header = trusted_header(chunk[:-1])
                if header is not None:
                    out.append(header)
        if len(self._buf) > p.MAX_ENCODED:
            self.decoder.feed(bytes(self._buf))  # counts the overflow and discards to the next 0
            self._buf.clear()
        return out


def trusted_header(chunk: bytes) -> tuple[int, int] | None:
    """(seq, type) of a chunk whose header passed the CRC (the Decoder already said: bad_value)."""
    try:
        raw = cobs.decode(chunk)
        _, mtype, seq, _, _ = p.HEADER.unpack_from(raw)
    except Exception:  # noqa: BLE001 - not a frame the Decoder would have got this far with
        return None
    return seq, mtype


# --- segment checks (the firmware's view) --------------------------------------------------------
def limit_violation(seg: Segment, cfg: p.Config) -> str | None:
    """Why a planned segment breaks the CONFIG limits (None if it does not): its whole path against
    [q_min, q_max], its speeds and accelerations against v_max and a_max (relative LIMIT_RTOL)."""
    lo, hi = np.asarray(cfg.q_min), np.asarray(cfg.q_max)
    vmax, amax = np.asarray(cfg.v_max) * (1 + LIMIT_RTOL), np.asarray(cfg.a_max) * (1 + LIMIT_RTOL)
    low, high = seg.extent()
    for name, bad, val in (("lowest", low < lo - POS_ATOL, low), ("highest", high > hi + POS_ATOL, high)):
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            return f"path of joint {j + 1} reaches {val[j]:.6g} ({name}), outside [{lo[j]:.6g}, {hi[j]:.6g}]"
    for name, lim in (("v0", vmax), ("v_cruise", vmax), ("a_acc", amax), ("a_dec", amax)):
        v = np.abs(np.asarray(getattr(seg, name)))
        if (v > lim).any():
            j = int(np.flatnonzero(v > lim)[0])
            return f"|{name}| of joint {j + 1} = {v[j]:.6g} above {lim[j] / (1 + LIMIT_RTOL):.6g}"
    return None


def config_refusal(msg: p.Config, hold: np.ndarray, at_rest: bool) -> p.NackReason | None:
    """Why the MCU refuses a CONFIG (None: it takes it): limits past the drives' (BAD_VALUE), the arm
    moving (NOT_AT_REST: limits change only at rest), or a range that leaves the resting arm outside
    it (LIMIT: every segment back would be refused)."""
    tol = 1 + LIMIT_RTOL
    ok = (
        np.all(np.asarray(msg.v_max) <= P.V_MAX * tol)
        and np.all(np.asarray(msg.a_max) <= P.A_MAX * tol)
        and np.all(np.asarray(msg.q_min) >= P.JOINT_LOWER - POS_ATOL - 1e-6 * np.abs(P.JOINT_LOWER))
        and np.all(np.asarray(msg.q_max) <= P.JOINT_UPPER + POS_ATOL + 1e-6 * np.abs(P.JOINT_UPPER))
    )
    if not ok:
        return p.NackReason.BAD_VALUE
    if not at_rest:
        return p.NackReason.NOT_AT_REST
    if np.any(hold < np.asarray(msg.q_min) - POS_ATOL) or np.any(hold > np.asarray(msg.q_max) + POS_ATOL):
        return p.NackReason.LIMIT
    return None
