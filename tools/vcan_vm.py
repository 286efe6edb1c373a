#!/usr/bin/env python3
"""Run a command inside a small virtual machine whose kernel has vcan (for hosts without CAN).

    python3 tools/vcan_vm.py [--cache DIR] [--timeout S] [--mem MB] -- COMMAND [ARG...]

The VM is qemu (TCG: software emulation, since KVM cannot run a guest on these machines) with a
stock Debian kernel.  It shares the host's root file system read-only over virtio-9p, with a
throwaway tmpfs overlay on top, so the project, its venv and python-can are simply there at the
same paths; it has no network device.  The command runs as root in the current directory, with
the host's environment; its output comes back on this process's stdout and its exit status is
this script's.  A VM that cannot be prepared or does not report a status is exit code 125.

What it needs, from Debian's packages: qemu-system-x86 (installed: `apt-get install
qemu-system-x86`), and, fetched with `apt-get download` and unpacked into the cache (never into
the host's /boot): the kernel package linux-image-<version>-amd64 and busybox-static.  The first
run fetches them (`--fetch-only` does only that); later runs reuse the cache.
"""
from __future__ import annotations

import argparse
import gzip
import hashlib
import io
import lzma
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

VM_ERROR = 125
DEFAULT_CACHE = Path(os.environ.get("FLEXRIG_VM_CACHE", Path.home() / ".cache" / "flexrig-vm"))
# There is no modules.dep in the initramfs: the modules load by hand, in dependency order.
MODULES = ["virtio_ring", "virtio", "virtio_pci_modern_dev", "virtio_pci_legacy_dev", "virtio_pci", "netfs", "fscache", "9pnet",
           "9pnet_virtio", "9p", "overlay", "can", "can-raw", "can-dev", "vcan"]
JOB_MOUNT = "/run/flexrig-vm-job"  # where the job folder appears inside the guest
STATUS_MARK = "flexrig-vm: exit status "

INIT = r"""#!/bin/busybox sh
B=/bin/busybox
$B mkdir -p /proc /sys /dev /mnt/ro /mnt/rw /mnt/root
$B mount -t proc proc /proc
$B mount -t sysfs sys /sys
$B mount -t devtmpfs dev /dev
fail() { echo "flexrig-vm: $*"; $B poweroff -f; }
for m in @MODULES@; do $B insmod /lib/modules/$m.ko || fail "cannot load module $m"; done
$B mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=loose,ro hostroot /mnt/ro || fail "cannot mount the host root"
$B mount -t tmpfs -o mode=0755 tmpfs /mnt/rw
$B mkdir -p /mnt/rw/upper /mnt/rw/work
$B mount -t overlay overlay -o lowerdir=/mnt/ro,upperdir=/mnt/rw/upper,workdir=/mnt/rw/work /mnt/root || fail "cannot mount the overlay"
$B mkdir -p /mnt/root@JOB@ /mnt/root/proc /mnt/root/sys /mnt/root/dev
$B mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 job /mnt/root@JOB@ || fail "cannot mount the job folder"
$B mount --move /proc /mnt/root/proc
$B mount --move /sys /mnt/root/sys
$B mount --move /dev /mnt/root/dev
$B mkdir -p /mnt/root/dev/pts /mnt/root/dev/shm
$B mount -t devpts devpts /mnt/root/dev/pts
$B mount -t tmpfs -o mode=1777 tmpfs /mnt/root/dev/shm
# devtmpfs has no /dev/fd, /dev/stdin, ... links
$B ln -sf /proc/self/fd /mnt/root/dev/fd
$B ln -sf /proc/self/fd/0 /mnt/root/dev/stdin
$B ln -sf /proc/self/fd/1 /mnt/root/dev/stdout
$B ln -sf /proc/self/fd/2 /mnt/root/dev/stderr
$B ip link set lo up
$B chroot /mnt/root /bin/sh @JOB@/cmd.sh < /mnt/root/dev/console > /mnt/root/dev/console 2>&1
rc=$?
echo $rc > /mnt/root@JOB@/rc
echo "@MARK@$rc"
$B sync
$B poweroff -f
"""


class VmError(RuntimeError):
    """The VM could not be prepared or did not report an exit status."""


def sh(*cmd: str, cwd: Path | None = None) -> str:
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise VmError(f"{shlex.join(cmd)} failed: {(r.stderr or r.stdout).strip().splitlines()[-1:]}")
    return r.stdout


def kernel_package() -> str:
    """The versioned kernel package the linux-image-amd64 metapackage points at."""
    for line in sh("apt-cache", "depends", "linux-image-amd64").splitlines():
        line = line.strip()
        if line.startswith("Depends:") and "linux-image-" in line:
            return line.split()[-1]
    raise VmError("apt-cache knows no linux-image-amd64 (run apt-get update)")


def fetch(cache: Path) -> Path:
    """Download and unpack the kernel and busybox-static into cache (once); returns the folder."""
    done = cache / "unpacked.ok"
    if done.exists():
        return cache
    cache.mkdir(parents=True, exist_ok=True)
    debs = cache / "debs"
    shutil.rmtree(debs, ignore_errors=True)
    debs.mkdir()
    os.chmod(debs, 0o777)  # apt's download user writes here
    sh("apt-get", "download", kernel_package(), "busybox-static", cwd=debs)
    for sub in ("kernel", "busybox"):
        shutil.rmtree(cache / sub, ignore_errors=True)
    for deb in debs.glob("*.deb"):
        sh("dpkg-deb", "-x", str(deb), str(cache / ("busybox" if "busybox" in deb.name else "kernel")))
    shutil.rmtree(debs)
    done.write_text("ok\n")
    return cache


def decompressed_kernel(cache: Path) -> Path:
    """The kernel as an uncompressed ELF (booted through its PVH entry: under TCG this saves the
    ~3 s the bzImage stub spends decompressing).  Written here because the kernel package does
    not ship scripts/extract-vmlinux; Debian compresses the image with xz."""
    out = cache / "vmlinux"
    if out.exists():
        return out
    bz = next((cache / "kernel" / "boot").glob("vmlinuz-*"))
    data = bz.read_bytes()
    start = data.find(b"\xfd7zXZ\x00")
    if start < 0:
        return bz  # not xz: boot the compressed image
    elf = lzma.LZMADecompressor(format=lzma.FORMAT_XZ).decompress(data[start:])
    if elf[:4] != b"\x7fELF":
        return bz
    out.write_bytes(elf)
    return out


def cpio_newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """An initramfs archive (cpio 'newc'): (path, mode, data) entries.  Written here because the
    host has no cpio; the format is 110-byte ASCII headers padded to 4 bytes."""
    buf = io.BytesIO()
    ino = 1
    for path, mode, data in entries + [("TRAILER!!!", 0, b"")]:
        name = path.encode() + b"\0"
        fields = [ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(name), 0]
        buf.write(b"070701" + b"".join(b"%08X" % f for f in fields) + name)
        buf.write(b"\0" * (-(110 + len(name)) % 4))
        buf.write(data)
        buf.write(b"\0" * (-len(data) % 4))
        ino += 1
    return buf.getvalue()


def initramfs(cache: Path) -> Path:
    """The initramfs (busybox, the modules, /init), rebuilt whenever this script's init changes."""
    init = INIT.replace("@MODULES@", " ".join(MODULES)).replace("@JOB@", JOB_MOUNT).replace("@MARK@", STATUS_MARK)
    out = cache / f"initramfs-{hashlib.sha256(init.encode()).hexdigest()[:12]}.cpio.gz"
    if out.exists():
        return out
    mods = next((cache / "kernel" / "lib" / "modules").iterdir())
    entries = [("bin", 0o40755, b""), ("lib", 0o40755, b""), ("lib/modules", 0o40755, b"")]
    entries.append(("bin/busybox", 0o100755, (cache / "busybox" / "bin" / "busybox").read_bytes()))
    for m in MODULES:
        found = list(mods.rglob(f"{m}.ko"))
        if not found:
            raise VmError(f"the kernel package has no module {m}.ko")
        entries.append((f"lib/modules/{m}.ko", 0o100644, found[0].read_bytes()))
    entries.append(("init", 0o100755, init.encode()))
    out.write_bytes(gzip.compress(cpio_newc(entries), 6))
    return out


def qemu_binary() -> str:
    q = shutil.which("qemu-system-x86_64")
    if q is None:
        raise VmError("qemu-system-x86_64 not found: apt-get install qemu-system-x86")
    return q


def run(command: list[str], cache: Path = DEFAULT_CACHE, timeout_s: float = 3600.0, mem_mb: int = 2048, cpus: int = 2) -> int:
    qemu = qemu_binary()
    fetch(cache)
    kernel, initrd = decompressed_kernel(cache), initramfs(cache)
    with tempfile.TemporaryDirectory(prefix="flexrig-vm-job-") as job:
        env = "".join(f"export {k}={shlex.quote(v)}\n" for k, v in os.environ.items() if k.isidentifier())
        Path(job, "cmd.sh").write_text(f"{env}cd {shlex.quote(os.getcwd())} || exit 125\n{shlex.join(command)}\n")
        args = [qemu, "-accel", "tcg", "-cpu", "max", "-smp", str(cpus), "-m", str(mem_mb), "-nographic", "-no-reboot", "-nic", "none",
                "-kernel", str(kernel), "-initrd", str(initrd),
                "-append", "console=ttyS0 quiet loglevel=3 panic=-1 rdinit=/init",
                "-fsdev", "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap",
                "-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot",
                "-fsdev", f"local,id=job,path={job},security_model=none",
                "-device", "virtio-9p-pci,fsdev=job,mount_tag=job"]
        t0 = time.monotonic()
        try:
            subprocess.run(args, stdin=subprocess.DEVNULL, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise VmError(f"the VM did not finish within {timeout_s:g} s") from None
        rc_file = Path(job, "rc")
        if not rc_file.exists():
            raise VmError("the VM stopped without reporting the command's exit status (see its console above)")
        rc = int(rc_file.read_text().strip() or VM_ERROR)
        print(f"flexrig-vm: the command exited {rc} after {time.monotonic() - t0:.0f} s in the VM", file=sys.stderr)
        return rc


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], usage="%(prog)s [options] -- COMMAND [ARG...]")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help=f"kernel/busybox cache (default {DEFAULT_CACHE})")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before the VM is stopped (default 3600)")
    p.add_argument("--mem", type=int, default=2048, help="guest memory in MB (default 2048)")
    p.add_argument("--cpus", type=int, default=2, help="guest CPUs (default 2)")
    p.add_argument("--fetch-only", action="store_true", help="fetch and prepare the kernel, busybox and initramfs, then stop")
    p.add_argument("command", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    cmd = a.command[1:] if a.command[:1] == ["--"] else a.command
    try:
        if a.fetch_only:
            fetch(a.cache)
            print(decompressed_kernel(a.cache), initramfs(a.cache))
            return 0
        if not cmd:
            p.error("no command given (put it after --)")
        return run(cmd, a.cache, a.timeout, a.mem, a.cpus)
    except VmError as e:
        print(f"flexrig-vm: error: {e}", file=sys.stderr)
        return VM_ERROR


if __name__ == "__main__":
    sys.exit(main())
