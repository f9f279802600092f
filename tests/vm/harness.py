"""Run a shell script as root inside a Linux VM that has SocketCAN (for the VM tests).

Hosts without SocketCAN (``AF_CAN`` unsupported) can still test against a real kernel:
virtme-ng (``vng``) boots the distribution kernel (``/boot/vmlinuz-*``, which has the
``vcan`` module) in QEMU on a copy-on-write view of the host's own filesystem, so the
project, its virtual environment and can-utils are all at the same paths inside.

    from .harness import run_in_vm, unavailable_reason      # in tests/vm/conftest.py
    if (why := unavailable_reason()) is None:
        r = run_in_vm('tools/vcan-up.sh vcan0 && ip -d link show vcan0 > "$FPEV_VM_OUT/link"',
                      rwdir=Path("vm-out"), timeout_s=300)
        print(r.returncode, r.stdout, r.elapsed)

Things that matter inside the guest (all handled here):

* Only ``rwdir`` is writable and kept: the rest of the host tree is read-only (``/work``)
  or an overlay that vanishes (``/tmp``, ``/usr``, ``/etc``, ...). The script gets
  ``$FPEV_VM_OUT`` = ``rwdir`` and must write everything it wants to keep there.
* The console (vng's stdout) loses and interleaves lines, so results never come from it:
  the script's stdout+stderr go to ``rwdir/guest.log`` and its exit status to
  ``rwdir/rc``; the console is only kept in ``rwdir/console.log`` for debugging.
* KVM hangs on these machines, so the guest is emulated (``--disable-kvm``): boot takes
  ~20 s on an idle host, 40-50 s on a busy one (with the modules udev would load for
  QEMU's emulated hardware blacklisted: they cost ~25 s more), and Python runs ~20x
  slower than on the host (``import can, numpy, cantools`` ~11 s). To help, the host
  filesystem is exported a second time with the guest's page cache on (9p
  ``cache=loose``) and bind-mounted over the venv, the standard library and the package,
  which is byte-compiled on the host first (the guest cannot write ``__pycache__``).
* The guest runs as root (``--user root``), so ``modprobe vcan`` works; ``PATH`` starts
  with the venv's ``bin/``.

Test infrastructure of a source checkout (``tools/``, ``tests/vm``), not part of the
package; only the standard library is used.

Command line, for poking at the VM by hand::

    .venv/bin/python tests/vm/harness.py --check
    .venv/bin/python tests/vm/harness.py --rwdir vm-out \
        -c 'tools/vcan-up.sh && ip -d link show vcan0'
"""

from __future__ import annotations

import argparse
import compileall
import contextlib
import fcntl
import os
import platform
import re
import shlex
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "VmResult",
    "VmUnavailable",
    "KernelImage",
    "find_kernel",
    "find_vng",
    "missing_prerequisites",
    "unavailable_reason",
    "run_in_vm",
    "vng_command",
]

REPO = Path(__file__).resolve().parents[2]
PACKAGE_DIR = REPO / "fpev_can"

#: Files the harness owns inside ``rwdir`` (rewritten on every run).
SCRIPT_FILE, WRAPPER_FILE = "vm-script.sh", "vm-wrapper.sh"
LOG_FILE, RC_FILE, TIMES_FILE, CONSOLE_FILE = "guest.log", "rc", "vm-times", "console.log"
SETUP_LOG_FILE, LOCK_FILE = "vm-setup.log", "vm.lock"

#: Host tools the guest uses (it sees the host's /usr); virtme-ng needs busybox for its
#: initramfs.
GUEST_TOOLS = {
    "candump": "can-utils",
    "cansend": "can-utils",
    "ip": "iproute2",
    "modprobe": "kmod",
    "timeout": "coreutils",
}
BUSYBOX_NAMES = ("busybox-static", "busybox.static", "busybox")
_SBIN_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
_GUEST_9P_TAG = "fpev.host"
#: Modules the guest's udev would load for QEMU's emulated hardware (KVM, AHCI/CD-ROM,
#: watchdog, crypto accelerators, input, ...). None is needed for vcan; loading them
#: under emulation made boot ~25 s slower (kvm alone ~12 s).
GUEST_MODULE_BLACKLIST = (
    "kvm,kvm_amd,kvm_intel,irqbypass,crct10dif_pclmul,crc32_pclmul,crc32c_intel,"
    "ghash_clmulni_intel,sha512_ssse3,sha256_ssse3,sha1_ssse3,aesni_intel,crypto_simd,"
    "cryptd,sr_mod,cdrom,sg,iTCO_wdt,intel_pmc_bxt,iTCO_vendor_support,ahci,libahci,"
    "libata,psmouse,evdev,serio_raw,i2c_i801,i2c_smbus,lpc_ich,pcspkr,intel_rapl_msr,"
    "intel_rapl_common,powernow_k8,joydev,floppy"
)


class VmUnavailable(RuntimeError):
    """The VM cannot be started here; ``str(exc)`` says what is missing."""

    def __init__(self, missing: list[str]):
        self.missing = list(missing)
        super().__init__("cannot boot the test VM: " + "; ".join(self.missing))


@dataclass(frozen=True)
class KernelImage:
    path: Path
    version: str
    modules: Path  # /lib/modules/<version>


@dataclass(frozen=True)
class VmResult:
    """What came back from one VM run.

    ``returncode`` is the guest script's exit status, read from ``rwdir/rc`` (written by
    the guest after the script ends), or None if the guest never got that far (boot
    failure, kernel panic, timeout). ``stdout`` is the script's stdout+stderr from
    ``rwdir/guest.log``: complete and in order, unlike ``console``.
    """

    returncode: int | None
    stdout: str
    elapsed: float  # host wall clock, vng start to exit
    console: str = ""  # vng stdout+stderr: kernel/guest console, lines may be lost
    vng_returncode: int | None = None
    timed_out: bool = False
    script_s: float | None = None  # guest clock, script start to end
    rwdir: Path | None = None

    @property
    def ok(self) -> bool:
        return self.returncode == 0

    @property
    def boot_s(self) -> float | None:
        """Host-side start (initramfs, QEMU, kernel boot) plus shutdown: elapsed - script."""
        return None if self.script_s is None else max(0.0, self.elapsed - self.script_s)

    def describe(self, tail: int = 40) -> str:
        """A failure report: status, timings, the last lines of the log and the console."""
        if self.returncode is None:
            status = (
                "timed out (QEMU killed)"
                if self.timed_out
                else f"the guest script did not finish (vng exit {self.vng_returncode})"
            )
        else:
            status = f"guest script exit {self.returncode}"
        boot = f"{self.boot_s:.1f} s" if self.boot_s is not None else "?"
        lines = [
            (
                f"VM run: {status}; {self.elapsed:.1f} s in all, boot+shutdown {boot}; "
                f"files in {self.rwdir}"
            )
        ]
        if self.stdout.strip():
            lines += [
                f"--- {LOG_FILE} (last {tail} lines) ---",
                *self.stdout.rstrip().splitlines()[-tail:],
            ]
        if self.console.strip() and not self.ok:
            lines += [
                f"--- console (last {tail} lines; may be incomplete) ---",
                *self.console.rstrip().splitlines()[-tail:],
            ]
        return "\n".join(lines)


def _version_key(version: str) -> list:
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in re.split(r"(\d+)", version) if p]


def find_kernel(
    boot: Path = Path("/boot"), modules_root: Path = Path("/lib/modules")
) -> KernelImage | None:
    """The newest ``boot/vmlinuz-<version>`` that has ``/lib/modules/<version>``."""
    found = []
    for image in boot.glob("vmlinuz-*"):
        version = image.name[len("vmlinuz-") :]
        if (modules_root / version).is_dir():
            found.append(KernelImage(image, version, modules_root / version))
    return max(found, key=lambda k: _version_key(k.version), default=None)


def _has_vcan_module(kernel: KernelImage) -> bool:
    can_dir = kernel.modules / "kernel" / "drivers" / "net" / "can"
    if any(can_dir.glob("vcan.ko*")):
        return True
    builtin = kernel.modules / "modules.builtin"
    with contextlib.suppress(OSError):
        return "/vcan.ko" in builtin.read_text()
    return False


def find_vng() -> Path | None:
    """``vng`` next to this interpreter (the venv), else on PATH, with ``virtme-run`` beside it."""
    candidates = [Path(sys.executable).parent / "vng"]
    if on_path := shutil.which("vng"):
        candidates.append(Path(on_path))
    for vng in candidates:
        if vng.is_file() and os.access(vng, os.X_OK) and (vng.parent / "virtme-run").exists():
            return vng
    return None


def _which(name: str) -> str | None:
    return shutil.which(name, path=os.environ.get("PATH", "") + ":" + _SBIN_PATH)


def missing_prerequisites(kernel: KernelImage | None = None) -> list[str]:
    """Everything that stops :func:`run_in_vm`, each item with how to fix it; [] if none.

    Cheap (a few stat calls): safe to call at test collection time.
    """
    missing = []
    if sys.platform != "linux" or platform.machine() != "x86_64":
        return [
            (
                f"the VM harness supports x86_64 Linux hosts only (this is "
                f"{sys.platform}/{platform.machine()})"
            )
        ]
    if find_vng() is None:
        missing.append(
            f"vng (virtme-ng) with virtme-run beside it: "
            f"{Path(sys.executable).parent}/pip install 'virtme-ng>=1.30' "
            "(the project's `vm` extra)"
        )
    if _which("qemu-system-x86_64") is None:
        missing.append("qemu-system-x86_64: apt-get install qemu-system-x86")
    kernel = kernel or find_kernel()
    if kernel is None:
        missing.append(
            "a kernel image /boot/vmlinuz-<version> with /lib/modules/<version>: "
            "apt-get install linux-image-amd64"
        )
    else:
        if not os.access(kernel.path, os.R_OK):
            missing.append(
                f"{kernel.path} is not readable by this user (e.g. sudo chmod 0644 {kernel.path})"
            )
        if not _has_vcan_module(kernel):
            missing.append(
                f"the vcan module for kernel {kernel.version} "
                f"({kernel.modules}/kernel/drivers/net/can/vcan.ko*): install "
                "Debian's linux-image-amd64"
            )
    if not any(_which(n) for n in BUSYBOX_NAMES):
        missing.append(
            "busybox (virtme-ng builds its initramfs with it): apt-get install busybox-static"
        )
    by_package: dict[str, list[str]] = {}
    for tool, package in GUEST_TOOLS.items():
        if _which(tool) is None:
            by_package.setdefault(package, []).append(tool)
    for package, tools in by_package.items():
        missing.append(f"{', '.join(tools)}: apt-get install {package}")
    return missing


def unavailable_reason() -> str | None:
    """None if the VM can be booted here, else one line saying what is missing."""
    missing = missing_prerequisites()
    return str(VmUnavailable(missing)) if missing else None


def _check_rwdir(rwdir: Path) -> Path:
    rwdir = Path(rwdir).resolve()
    # vng passes the path on QEMU's and the kernel's command line unquoted.
    if re.search(r"[\s,=:\"'\\]", str(rwdir)):
        raise ValueError(f"rwdir {rwdir} must not contain spaces, commas, '=', ':' or quotes")
    rwdir.mkdir(parents=True, exist_ok=True)
    return rwdir


def _cached_dirs(rwdir: Path) -> list[str]:
    """Read-only trees to serve from the guest's page cache: venv, stdlib, project package."""
    dirs = []
    for tree in (sys.prefix, sysconfig.get_paths()["stdlib"], str(PACKAGE_DIR)):
        d = os.path.realpath(tree)
        # virtme-ng overlays these (guest writes go to RAM): a bind over one would hide it.
        if d in ("/", "/usr", "/etc", "/lib", "/var", "/tmp", "/home", "/opt", "/srv") or d in dirs:
            continue
        # A bind over a folder that holds rwdir would hide rwdir.
        if str(rwdir) == d or str(rwdir).startswith(d.rstrip("/") + "/"):
            continue
        dirs.append(d)
    return dirs


def _wrapper(rwdir: Path, cached: list[str], env: dict[str, str], cwd: Path) -> str:
    q = shlex.quote
    out = q(str(rwdir))
    venv_bin = q(str(Path(sys.executable).parent))
    lines = [
        "#!/bin/bash",
        "# Generated by tests/vm/harness.py: runs vm-script.sh, keeps its log and exit status.",
        f"out={out}",
        'echo "start $(cut -d" " -f1 /proc/uptime)" > "$out/vm-times"',
        f"export PATH={venv_bin}:{_SBIN_PATH}",
        f'export VIRTUAL_ENV={q(sys.prefix)} FPEV_VM_OUT="$out" FPEV_REPO={q(str(REPO))}',
        "export FPEV_IN_VM=1 LANG=C.UTF-8 PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1",
        # Only the overlays (/tmp, ...) are writable outside rwdir.
        "export HOME=/tmp/vm-home MPLCONFIGDIR=/tmp/vm-home/mpl XDG_CACHE_HOME=/tmp/vm-home/cache",
        'mkdir -p "$HOME"',
    ]
    lines += [f"export {k}={q(v)}" for k, v in env.items()]
    lines.append("{")
    if cached:
        lines += [
            "  mkdir -p /run/fpev-host",
            (
                f"  if mount -t 9p -o ro,trans=virtio,version=9p2000.L,access=any,msize=524288,"
                f"cache=loose {_GUEST_9P_TAG} /run/fpev-host; then"
            ),
            *[
                f"    mount --bind /run/fpev-host{q(d)} {q(d)} && echo cached {q(d)}"
                for d in cached
            ],
            "  else echo 'no cached mount; Python will be slower'; fi",
        ]
    lines += [
        '  echo "user $(id -un), kernel $(uname -r)"',
        f'}} > "$out/{SETUP_LOG_FILE}" 2>&1',
        'echo "script $(cut -d" " -f1 /proc/uptime)" >> "$out/vm-times"',
        f"cd {q(str(cwd))} || exit 125",
        f'bash "$out/{SCRIPT_FILE}" > "$out/{LOG_FILE}" 2>&1 < /dev/null',
        "rc=$?",
        'echo "end $(cut -d" " -f1 /proc/uptime)" >> "$out/vm-times"',
        f'echo "$rc" > "$out/{RC_FILE}.tmp" && mv "$out/{RC_FILE}.tmp" "$out/{RC_FILE}"',
        "sync",
        'exit "$rc"',
    ]
    return "\n".join(lines) + "\n"


def vng_command(
    kernel: KernelImage,
    vng: Path,
    rwdir: Path,
    wrapper: Path,
    *,
    cpus: int = 2,
    memory: str = "2G",
    cached: bool = True,
) -> list[str]:
    """The vng invocation (without the PATH it needs: vng's own folder first)."""
    cmd = [
        str(vng),
        "-r",
        str(kernel.path),
        "--disable-kvm",
        "--force-9p",
        "--cpus",
        str(cpus),
        "--memory",
        memory,
        "--user",
        "root",
        f"--rwdir={rwdir}",
        # Kernel log on the console (console.log) to debug boots that fail.
        "--verbose",
        f"--append=module_blacklist={GUEST_MODULE_BLACKLIST}",
    ]
    if cached:
        cmd.append(
            f"--qemu-opts=-fsdev local,id=fpevhost,path=/,security_model=none,"
            f"readonly=on,multidevs=remap -device virtio-9p-pci,fsdev=fpevhost,"
            f"mount_tag={_GUEST_9P_TAG}"
        )
    cmd += ["--exec", f"/bin/bash {wrapper}"]
    return cmd


def _precompile() -> None:
    """Byte-compile the project on the host: the guest cannot write ``__pycache__``."""
    with contextlib.suppress(Exception):
        compileall.compile_dir(str(PACKAGE_DIR), quiet=2, workers=1)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _script_seconds(times: str) -> float | None:
    marks = dict(line.split()[:2] for line in times.splitlines() if len(line.split()) >= 2)
    try:
        return float(marks["end"]) - float(marks["start"])
    except (KeyError, ValueError):
        return None


def _kill_group(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_in_vm(
    script: str,
    rwdir: Path,
    timeout_s: float,
    *,
    cpus: int = 2,
    memory: str = "2G",
    env: dict[str, str] | None = None,
    cwd: Path = REPO,
    kernel: KernelImage | None = None,
    cached: bool = True,
) -> VmResult:
    """Boot the VM, run ``script`` with bash as root in ``cwd``, return its result.

    ``rwdir`` (created if needed; absolute path without spaces, commas or '=') is the
    only host folder the guest can write; the script finds it in ``$FPEV_VM_OUT``.
    ``env`` adds exported variables. ``timeout_s`` bounds the whole run, boot included;
    on expiry QEMU is killed and ``returncode`` is None. Raises :class:`VmUnavailable`
    if a prerequisite is missing. Runs on one ``rwdir`` are serialized by a lock file.
    """
    kernel = kernel or find_kernel()
    missing = missing_prerequisites(kernel)
    if missing:
        raise VmUnavailable(missing)
    vng = find_vng()
    assert kernel is not None and vng is not None
    rwdir = _check_rwdir(rwdir)
    with open(rwdir / LOCK_FILE, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for name in (LOG_FILE, RC_FILE, RC_FILE + ".tmp", TIMES_FILE, CONSOLE_FILE, SETUP_LOG_FILE):
            (rwdir / name).unlink(missing_ok=True)
        cached_dirs = _cached_dirs(rwdir) if cached else []
        (rwdir / SCRIPT_FILE).write_text(script if script.endswith("\n") else script + "\n")
        wrapper = rwdir / WRAPPER_FILE
        wrapper.write_text(_wrapper(rwdir, cached_dirs, dict(env or {}), Path(cwd)))
        _precompile()
        cmd = vng_command(
            kernel, vng, rwdir, wrapper, cpus=cpus, memory=memory, cached=bool(cached_dirs)
        )
        host_env = dict(os.environ, PATH=f"{vng.parent}:{os.environ.get('PATH', _SBIN_PATH)}")
        t0 = time.monotonic()
        timed_out = False
        # Own session: on timeout the whole group (vng, QEMU) is killed, nothing else.
        with open(rwdir / CONSOLE_FILE, "wb") as console:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=console,
                stderr=subprocess.STDOUT,
                cwd=str(cwd),
                env=host_env,
                start_new_session=True,
            )
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                timed_out = True
                _kill_group(proc)
        elapsed = time.monotonic() - t0
        rc_text = _read(rwdir / RC_FILE).strip()
        return VmResult(
            returncode=int(rc_text) if re.fullmatch(r"-?\d+", rc_text) else None,
            stdout=_read(rwdir / LOG_FILE),
            elapsed=elapsed,
            console=_read(rwdir / CONSOLE_FILE),
            vng_returncode=None if timed_out else proc.returncode,
            timed_out=timed_out,
            script_s=_script_seconds(_read(rwdir / TIMES_FILE)),
            rwdir=rwdir,
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tests/vm/harness.py", description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="only report missing prerequisites")
    p.add_argument(
        "--rwdir", type=Path, default=Path(os.environ.get("FPEV_VM_OUT") or REPO / "vm-out")
    )
    p.add_argument("--timeout", type=float, default=300.0)
    p.add_argument("--no-cache", action="store_true", help="do not use the page-cached 9p mount")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-c", dest="command", help="shell command to run in the guest")
    g.add_argument("script", nargs="?", type=Path, help="shell script to run in the guest")
    args = p.parse_args(argv)
    if args.check or (args.command is None and args.script is None):
        why = unavailable_reason()
        print(why or f"VM prerequisites present (kernel {find_kernel().path}, vng {find_vng()})")
        return 1 if why else 0
    script = args.command if args.command is not None else args.script.read_text()
    try:
        r = run_in_vm(script, args.rwdir, args.timeout, cached=not args.no_cache)
    except VmUnavailable as exc:
        print(exc, file=sys.stderr)
        return 2
    sys.stdout.write(r.stdout)
    report = r.describe()
    print(report.splitlines()[0] if r.ok else report, file=sys.stderr)
    return r.returncode if r.returncode is not None else 125


if __name__ == "__main__":
    sys.exit(main())
