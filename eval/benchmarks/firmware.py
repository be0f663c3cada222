"""Firmware benchmark: the Cortex-M4F image's flash and RAM use against the STM32F407ZGT6 (1 MB, 128 KB SRAM),
and the worst-case time of one 1 kHz tick against its 1 ms budget, measured on the host build and stated
for the target.

    .venv/bin/python -m eval.benchmarks.firmware [--repeats 5] [--no-qemu] [--json out.json]

Size: build/firmware/dragonpick.elf (`make -C policies/deploy/firmware target`). Flash is what the .bin
holds (vectors, code, constants, .data's initial values); RAM is .data + .bss + the reserved stack, all
in the 128 KB SRAM block (the 64 KB CCM is left free).

Tick time. One loop (policies/deploy/firmware/bench) does what the board's SysTick handler does, around
the core only: dp_core_rx of that tick's bytes, feedback of an ideal servo, dp_core_tick, dp_core_setpoint,
dp_core_tx. The bytes come from tick_load.c, built with the core's COBS and CRC, so the host build and the
Cortex-M4F image run the same 10 000-tick stream: "busy" (the worst case: an IMMEDIATE SEGMENT re-planned
from the moving setpoint on every tick, two in one tick every 100 ticks as a 921 600 baud line can deliver,
TELEMETRY every 2 ms, HEARTBEATs, STOPs, an ESTOP and CLEAR, corrupted frames) and "nominal" (SEGMENT and
TELEMETRY at 50 Hz). The two builds' output streams are digested (FNV-1a): equal digests say the M4F
image computed every output byte as the host build did.

- Host: each tick's time is its minimum over `--repeats` runs (its own cost without the scheduler's
  interruptions); the maximum over the ticks is the worst case. The output is decoded with
  policies.deploy.protocol to count what the ticks did.
- Target: QEMU's netduinoplus2 with -icount shift=0 runs the image; one instruction takes 1 ns of the
  board's clock, so the SysTick counts of the worst tick (x 1e9 / 168e6) are its instructions. Cycles
  follow from the instruction mix the core executes, traced by QEMU (-d in_asm,exec on a 60-tick run)
  and priced with the Cortex-M4's timings (ARM DDI 0439 table 3-1 and the FPU's table 7-1: loads and
  stores 2, VDIV/VSQRT 14, VMLA 3, taken branches 1 + refill), once with every fetch hitting the flash
  accelerator (ART) and once with every branch target missing it (5 wait states at 168 MHz): a range.
  Limits: QEMU counts instructions, not cycles; the pricing ignores bus contention and data-cache misses
  on constants in flash. The board's own diagnostic line (USART2) reports the real cycles on the chip.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

FLASH_BYTES = 1024 * 1024
#: the 128 KB SRAM block the linker script puts .data, .bss and the stack in (the chip's 192 KB counts
#: the 64 KB CCM too, which the image leaves free)
RAM_BYTES = 128 * 1024
HCLK_HZ = 168e6
TICK_S = 1e-3
TICKS = 10_000  # the stream's length: what bench/tick_bench_target.c runs (BENCH_TICKS)
FLASH_SECTIONS = (".isr_vector", ".text", ".ARM.exidx", ".data")
RAM_SECTIONS = (".stack", ".data", ".bss")
ART_MISS_CYCLES = 5  # flash wait states at 168 MHz, paid when a branch target is not in the ART's cache
#: Functions of the benchmark's own stream generator and start-up, left out of the instruction mix.
NOT_THE_TICK = {
    "frame", "segment", "uniform", "tick_load_bytes", "tick_load_init", "put_u16", "put_u32", "put_f32",
    "next_seq", "main", "run", "board_diag_put", "board_diag_num", "Reset_Handler", "memset",
    "board_clock_init", "board_usart_init", "dp_core_init",
}  # fmt: skip
_CONDS = {"eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le"}
_BENCH_LINE = re.compile(r"dpbench load=(\w+)((?: \w+=\d+)+)")


def sizes(elf: Path) -> dict[str, Any]:
    """Section sizes of the ELF (arm-none-eabi-size -A) and flash/RAM use against the F407ZGT6."""
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec: dict[str, int] = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sum(sec.get(s, 0) for s in FLASH_SECTIONS)
    ram = sum(sec.get(s, 0) for s in RAM_SECTIONS)
    return {
        "sections": sec,
        "flash_bytes": flash,
        "flash_fraction": flash / FLASH_BYTES,
        "ram_bytes": ram,
        "ram_fraction": ram / RAM_BYTES,
        "ram_static_bytes": ram - sec.get(".stack", 0),
        "stack_bytes": sec.get(".stack", 0),
    }


def host_tick(bench: Path, load: str, repeats: int) -> dict[str, Any]:
    """Run the host build's tick loop on one load; its timings plus what its output shows it did."""
    from policies.deploy import protocol as p

    with tempfile.TemporaryDirectory(prefix="dpfw-bench-") as tmp:
        tx = Path(tmp) / "tx.bin"
        r = subprocess.run([str(bench), load, str(TICKS), str(repeats), str(tx)], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"tick_bench failed: {r.stderr}")
        res = json.loads(r.stdout)
        frames = p.Decoder().feed(tx.read_bytes())
    tel = [f.msg for f in frames if isinstance(f.msg, p.Telemetry)]
    res["decoded_telemetry"] = len(tel)
    res["moving_fraction"] = sum(m.state == p.McuState.MOVING for m in tel) / max(1, len(tel))
    res["decoded_nacks"] = sum(isinstance(f.msg, p.Nack) for f in frames)
    return res


def _run_until(cmd: list[str], diag: Path, marker: str, timeout: float) -> str:
    """Run QEMU until `marker` appears in its USART2 file; that file's text."""
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = diag.read_text(errors="replace") if diag.exists() else ""
            if marker in text:
                return text
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(f"no {marker!r} from {cmd[-1]} within {timeout} s")
    finally:
        proc.kill()
        proc.wait()


def _qemu(elf: Path, diag: Path, *extra: str) -> list[str]:
    return ["qemu-system-arm", "-M", "netduinoplus2", "-nographic", "-monitor", "none", "-serial", "null",
            "-serial", f"file:{diag}", "-kernel", str(elf), *extra]  # fmt: skip


def target_counts(elf: Path) -> dict[str, dict[str, int]]:
    """The image's own tick benchmark under QEMU -icount shift=0: its dpbench lines, per load."""
    with tempfile.TemporaryDirectory(prefix="dpfw-qemu-") as tmp:
        diag = Path(tmp) / "usart2.txt"
        text = _run_until(_qemu(elf, diag, "-icount", "shift=0"), diag, "dpbench done", 120)
    out = {}
    for m in _BENCH_LINE.finditer(text):
        out[m.group(1)] = {k: int(v) for k, v in (kv.split("=") for kv in m.group(2).split())}
    return out


def _cycles(mnemonic: str, operands: str, miss: bool) -> float:
    """Cycles of one Cortex-M4 instruction (see the module docstring); miss: the branch target is fetched
    from flash through its wait states."""
    base = mnemonic.split(".")[0]
    refill = 1 + (ART_MISS_CYCLES if miss else 0)
    regs = operands.count(",") + 1 if "{" in operands else 1
    if base in ("vdiv", "vsqrt"):
        return 14
    if base in ("vmla", "vmls", "vnmla", "vnmls", "vfma", "vfms"):
        return 3
    if base in ("vldr", "vstr"):
        return 2
    if base in ("vpush", "vpop", "vldm", "vstm", "vldmia", "vstmia", "vldmdb", "vstmdb"):
        return 1 + regs
    if base.startswith("v"):
        return 1
    if base in ("push", "stm", "stmia", "stmdb"):
        return 1 + regs
    if base in ("pop", "ldm", "ldmia"):
        return 1 + regs + (refill if "pc" in operands else 0)
    if base in ("ldrd", "strd"):
        return 3
    if base.startswith(("ldr", "str")):
        return 2
    if base in ("sdiv", "udiv"):
        return 7  # 2..12
    if base in ("mla", "mls"):
        return 2
    if base in ("b", "bl", "bx", "blx"):
        return 1 + refill
    if base in ("cbz", "cbnz") or (base.startswith("b") and base[1:] in _CONDS):
        return 1 + refill / 2  # taken about half the time
    if base.startswith("it"):
        return 0.5  # often folded into the previous instruction
    return 1


def instruction_mix(elf: Path) -> dict[str, Any]:
    """QEMU's trace of the 60-tick image (every translated block and each execution of it): the executed
    mix of the tick's code and its cycles per instruction on a Cortex-M4, without and with ART misses."""
    with tempfile.TemporaryDirectory(prefix="dpfw-mix-") as tmp:
        diag, log = Path(tmp) / "usart2.txt", Path(tmp) / "trace.txt"
        _run_until(_qemu(elf, diag, "-d", "in_asm,exec,nochain", "-D", str(log)), diag, "dpbench done", 120)
        lines = log.read_text(errors="replace").splitlines()
    blocks: dict[int, tuple[str, list[tuple[str, str]]]] = {}
    runs: collections.Counter[int] = collections.Counter()
    fn, insns, pc = "", [], None
    for line in lines:
        if line.startswith("IN: "):
            fn, insns, pc = line[4:].strip(), [], None
        elif line.startswith("0x"):
            m = re.match(r"0x([0-9a-f]+):\s+[0-9a-f]{4}(?: [0-9a-f]{4})?\s+(\S+)\s*(.*)", line)
            if m:
                pc = int(m.group(1), 16) if pc is None else pc
                insns.append((m.group(2), m.group(3)))
        elif line.startswith("Trace"):
            m = re.search(r"\[[0-9a-f]+/([0-9a-f]+)/", line)
            if m:
                runs[int(m.group(1), 16)] += 1
        elif not line.strip() and pc is not None:
            blocks[pc] = (fn, insns)
            pc = None
    mix: collections.Counter[tuple[str, str]] = collections.Counter()
    for start, n in runs.items():
        if start in blocks and blocks[start][0] not in NOT_THE_TICK:
            for insn in blocks[start][1]:
                mix[insn] += n
    total = sum(mix.values())
    cpi = {miss: sum(n * _cycles(mn, ops, miss) for (mn, ops), n in mix.items()) / total for miss in (False, True)}
    by_mnemonic: collections.Counter[str] = collections.Counter()
    for (mn, _), n in mix.items():
        by_mnemonic[mn.split(".")[0]] += n
    return {
        "instructions": total,
        "cpi_art_hits": cpi[False],
        "cpi_art_misses": cpi[True],
        "top": {k: v / total for k, v in by_mnemonic.most_common(8)},
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Build, measure, print and return the results."""
    ap = argparse.ArgumentParser(prog="python -m eval.benchmarks.firmware", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="host runs of each stream (each tick's minimum is kept)")
    ap.add_argument("--no-qemu", action="store_true", help="host build only (no instruction count under QEMU)")
    ap.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = ap.parse_args(argv)

    from policies.deploy.firmware import qemu

    if not shutil.which("arm-none-eabi-gcc"):
        print("skipped: no arm-none-eabi-gcc (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)", flush=True)
        return {}
    qemu.build("target")
    qemu.build("bench")
    s = sizes(qemu.ELF)
    res: dict[str, Any] = {"size": s, "host": {}}
    print(
        f"flash {s['flash_bytes']:,} B of {FLASH_BYTES // 1024} KB ({s['flash_fraction']:.2%}), "
        f"RAM {s['ram_bytes']:,} B of the {RAM_BYTES // 1024} KB SRAM ({s['ram_fraction']:.2%}): "
        f"{s['ram_static_bytes']:,} B data+bss, {s['stack_bytes']:,} B stack",
        flush=True,
    )
    for load in ("busy", "nominal"):
        h = host_tick(qemu.BUILD / "tick_bench", load, args.repeats)
        res["host"][load] = h
        print(
            f"host    {load:8s} worst tick {h['max_ns'] / 1e3:6.2f} us ({h['max_ns'] / (TICK_S * 1e9):.2%} of 1 ms), "
            f"p99.9 {h['p999_ns'] / 1e3:.2f} us, median {h['p50_ns'] / 1e3:.2f} us "
            f"(raw max {h['raw_max_ns'] / 1e3:.0f} us with the scheduler); {h['applied']} segments started, "
            f"{h['decoded_telemetry']} telemetry decoded",
            flush=True,
        )
    if args.no_qemu or not shutil.which("qemu-system-arm"):
        print("target: skipped (--no-qemu or no qemu-system-arm)", flush=True)
    else:
        counts = target_counts(qemu.BUILD / "tick_bench_target.elf")
        mix = instruction_mix(qemu.BUILD / "tick_bench_mix.elf")
        res["target"] = {"instruction_mix": mix}
        lo, hi = mix["cpi_art_hits"], mix["cpi_art_misses"]
        for load, c in counts.items():
            insns = c["max_counts"] * 1e9 / HCLK_HZ
            same = c["tx_fnv1a"] == res["host"][load]["tx_fnv1a"]
            t = {
                **c,
                "worst_instructions": round(insns),
                "mean_instructions": round(c["mean_counts"] * 1e9 / HCLK_HZ),
                "worst_us": (insns * lo / HCLK_HZ * 1e6, insns * hi / HCLK_HZ * 1e6),
                "output_equals_host": same,
            }
            res["target"][load] = t
            print(
                f"target  {load:8s} worst tick {t['worst_instructions']:,} instructions (QEMU -icount), CPI "
                f"{lo:.2f}-{hi:.2f} -> {t['worst_us'][0]:.0f}-{t['worst_us'][1]:.0f} us at 168 MHz "
                f"({t['worst_us'][1] / (TICK_S * 1e6):.0%} of 1 ms at most); mean {t['mean_instructions']:,}; "
                f"output {'identical to' if same else 'DIFFERS from'} the host build's",
                flush=True,
            )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
