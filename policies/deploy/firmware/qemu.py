"""The cross-built firmware in QEMU's netduinoplus2 (an STM32F405: the F407's Cortex-M4F, USART and SysTick).

Builds the image with the firmware Makefile, boots it with USART1 on a pty and USART2 (diagnostics) in a
file, and gives the host a serial port through a relay: a second pty whose host -> MCU wire can be cut, as
if the host fell silent with the cable in place. `python -m policies.deploy.firmware.qemu` prints
`PORT <path>` and serves until Ctrl-C. docs/firmware.md has the rest.
"""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import subprocess
import tempfile
import threading
import time
import tty
from pathlib import Path

FIRMWARE_DIR = Path(__file__).resolve().parent
ROOT = FIRMWARE_DIR.parents[2]
BUILD = ROOT / "build" / "firmware"
ELF = BUILD / "dragonpick.elf"
#: QEMU's pty chardev looks for a reader once a second and drops output until it has found one.
CONNECT_WAIT = 1.1
_PTY_LINE = re.compile(r"char device redirected to (/dev/pts/\d+) \(label serial0\)")


def _die_with_parent() -> None:
    """In the child before exec (Linux): SIGTERM when the parent dies, so no QEMU outlives a killed test."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def build(goal: str = "target") -> str:
    """Run `make -C policies/deploy/firmware GOAL` and return its output; RuntimeError when it fails."""
    r = subprocess.run(["make", "-C", str(FIRMWARE_DIR), goal], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"make {goal} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}")
    return r.stdout


class QemuBoard:
    """One QEMU process running the image; `port` is the host end of the relay (a pty path).

    icount: QEMU's -icount shift (None: real-time clock). With shift 0 every instruction takes 1 ns of
    the board's time, so the SysTick cycle counts of the diagnostic line count instructions (x 0.168).
    """

    def __init__(self, elf: Path = ELF, *, icount: int | None = None, diag: Path | None = None) -> None:
        self.elf = Path(elf)
        self.icount = icount
        self._tmp = None if diag is not None else tempfile.TemporaryDirectory(prefix="dpfw-")
        self.diag = Path(diag) if diag is not None else Path(self._tmp.name) / "usart2.txt"
        self.cut = threading.Event()  # set: bytes from the host are dropped (the host went silent)
        self.to_mcu = 0
        self.to_host = 0
        self._stop = threading.Event()
        self._proc: subprocess.Popen[str] | None = None
        self._fds: list[int] = []
        self._relay: threading.Thread | None = None
        self.port = ""
        self.qemu_pty = ""

    def __enter__(self) -> QemuBoard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def command(self) -> list[str]:
        """The qemu-system-arm command line this board runs."""
        cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none"]
        cmd += ["-serial", "pty", "-serial", f"file:{self.diag}", "-kernel", str(self.elf)]
        if self.icount is not None:
            cmd += ["-icount", f"shift={self.icount}"]
        return cmd

    def start(self, timeout: float = 10.0) -> QemuBoard:
        """Boot QEMU, find its pty, open the relay and wait until QEMU reads from it."""
        if not self.elf.exists():
            raise FileNotFoundError(f"{self.elf}: build it first (make -C {FIRMWARE_DIR} target)")
        self._proc = subprocess.Popen(
            self.command(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            preexec_fn=_die_with_parent,
        )
        deadline = time.monotonic() + timeout
        lines = []
        while time.monotonic() < deadline:
            line = self._proc.stdout.readline()  # type: ignore[union-attr]
            if not line:
                break
            lines.append(line)
            m = _PTY_LINE.search(line)
            if m:
                self.qemu_pty = m.group(1)
                break
        if not self.qemu_pty:
            self.close()
            raise RuntimeError(f"QEMU printed no pty for serial0: {''.join(lines)!r}")
        threading.Thread(target=self._drain_stdout, daemon=True).start()
        qfd = os.open(self.qemu_pty, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(qfd)
        host_master, host_slave = os.openpty()
        tty.setraw(host_slave)  # no echo, no line discipline, before the host opens it
        os.set_blocking(host_master, False)
        self._fds = [qfd, host_master, host_slave]  # host_slave stays open: the master never sees a hang-up
        self.port = os.ttyname(host_slave)
        self._relay = threading.Thread(target=self._relay_loop, args=(qfd, host_master), daemon=True)
        self._relay.start()
        time.sleep(CONNECT_WAIT)
        return self

    def _drain_stdout(self) -> None:
        proc = self._proc
        if proc is not None and proc.stdout is not None:
            for _ in proc.stdout:
                pass

    def _relay_loop(self, qfd: int, host: int) -> None:
        """Copy bytes both ways without ever blocking: QEMU takes one byte at a time, as the firmware reads
        its USART, so bytes for it wait here, not in the host's pty (whose writes would time out)."""
        os.set_blocking(qfd, False)
        pending = bytearray()  # host -> MCU, not yet taken by QEMU
        while not self._stop.is_set():
            try:
                ready, writable, _ = select.select([qfd, host], [qfd] if pending else [], [], 0.05)
            except (OSError, ValueError):
                return
            try:
                if qfd in writable:
                    del pending[: os.write(qfd, pending)]
                for fd in ready:
                    data = os.read(fd, 4096)
                    if fd == qfd:
                        self.to_host += len(data)
                        try:
                            os.write(host, data)
                        except BlockingIOError:
                            pass  # a host that does not read loses bytes, as on a real line
                    elif not self.cut.is_set():
                        self.to_mcu += len(data)
                        pending += data
            except BlockingIOError:
                continue
            except OSError:
                return

    def diag_lines(self) -> list[str]:
        """The diagnostic lines the firmware wrote on USART2 so far (one a second)."""
        try:
            text = self.diag.read_text(errors="replace")
        except FileNotFoundError:
            return []
        return [s.strip() for s in text.split("\n")[:-1] if s.startswith("dpfw ")]  # complete lines only

    def diag_values(self) -> dict[str, int | str]:
        """The newest diagnostic line as key -> value (numbers as int)."""
        lines = self.diag_lines()
        if not lines:
            return {}
        out: dict[str, int | str] = {}
        for item in lines[-1].split()[1:]:
            key, _, value = item.partition("=")
            out[key] = int(value) if value.isdigit() else (value or "1")
        return out

    @property
    def running(self) -> bool:
        """Whether the QEMU process still runs."""
        return self._proc is not None and self._proc.poll() is None

    def close(self) -> None:
        """Stop the relay and QEMU, close the ptys."""
        self._stop.set()
        if self._relay is not None:
            self._relay.join(timeout=1.0)
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def main(argv: list[str] | None = None) -> int:
    """CLI: build, boot and print the host's port; serve until SIGINT/SIGTERM."""
    ap = argparse.ArgumentParser(prog="python -m policies.deploy.firmware.qemu", description=__doc__.split("\n")[0])
    ap.add_argument("--no-build", action="store_true", help="boot the existing build/firmware/dragonpick.elf")
    ap.add_argument("--icount", type=int, default=None, help="QEMU -icount shift (instruction-counted clock)")
    ap.add_argument("--diag", type=Path, default=None, help="file for USART2's diagnostic lines")
    args = ap.parse_args(argv)
    if not args.no_build:
        build()
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with QemuBoard(icount=args.icount, diag=args.diag) as board:
        print(f"PORT {board.port}", flush=True)
        print(f"DIAG {board.diag}", flush=True)
        try:
            while not done.wait(1.0) and board.running:
                pass
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
