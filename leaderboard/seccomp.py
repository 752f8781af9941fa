"""A small seccomp filter for the scoring sandbox, as the raw classic-BPF program bwrap's ``--seccomp``
loads before it runs the policy process.

It refuses (``EPERM``) the system calls that leave or reshape namespaces and the kernel interfaces a
policy has no use for: ``unshare``, ``setns``, ``clone`` with any namespace flag, ``mount`` and the new
mount API, ``pivot_root``, ``chroot``, ``ptrace``, ``process_vm_readv/writev``, the key-management
calls, ``bpf``, ``perf_event_open``, ``userfaultfd``, ``io_uring``, module loading and ``kexec``.
``clone3`` answers ``ENOSYS`` (its flags sit in memory a filter cannot read), so the C library falls
back to ``clone``, whose flags it can. A process of another architecture (or the x32 ABI) is killed.
Everything else is allowed: the filter narrows the kernel's surface, the isolation itself comes from
the namespaces, the unprivileged user and the missing capabilities.
"""

from __future__ import annotations

import errno
import platform
import struct

# classic BPF opcodes
_LD_W_ABS = 0x20
_JEQ_K = 0x15
_JGE_K = 0x35
_JSET_K = 0x45
_RET_K = 0x06

_ALLOW = 0x7FFF0000
_ERRNO = 0x00050000
_KILL_PROCESS = 0x80000000

# offsets in struct seccomp_data
_NR, _ARCH, _ARG0 = 0, 4, 16

CLONE_NAMESPACES = 0x7E020080  # NEWNS | NEWCGROUP | NEWUTS | NEWIPC | NEWUSER | NEWPID | NEWNET | NEWTIME

# (audit arch, {name: number}, x32 bit or None), from the kernel's syscall tables
_ARCHES = {
    "x86_64": (0xC000003E, 0x40000000, {
        "unshare": 272, "setns": 308, "clone": 56, "clone3": 435, "mount": 165, "umount2": 166,
        "pivot_root": 155, "chroot": 161, "ptrace": 101, "process_vm_readv": 310, "process_vm_writev": 311,
        "keyctl": 250, "add_key": 248, "request_key": 249, "bpf": 321, "perf_event_open": 298,
        "userfaultfd": 323, "io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427,
        "open_tree": 428, "move_mount": 429, "fsopen": 430, "fsconfig": 431, "fsmount": 432, "fspick": 433,
        "mount_setattr": 442, "init_module": 175, "finit_module": 313, "delete_module": 176, "kexec_load": 246,
        "kexec_file_load": 320, "open_by_handle_at": 304, "name_to_handle_at": 303, "acct": 163,
        "swapon": 167, "swapoff": 168, "reboot": 169, "personality": 135}),
    "aarch64": (0xC00000B7, None, {
        "unshare": 97, "setns": 268, "clone": 220, "clone3": 435, "mount": 40, "umount2": 39,
        "pivot_root": 41, "chroot": 51, "ptrace": 117, "process_vm_readv": 270, "process_vm_writev": 271,
        "keyctl": 219, "add_key": 217, "request_key": 218, "bpf": 280, "perf_event_open": 241,
        "userfaultfd": 282, "io_uring_setup": 425, "io_uring_enter": 426, "io_uring_register": 427,
        "open_tree": 428, "move_mount": 429, "fsopen": 430, "fsconfig": 431, "fsmount": 432, "fspick": 433,
        "mount_setattr": 442, "init_module": 105, "finit_module": 273, "delete_module": 106, "kexec_load": 104,
        "kexec_file_load": 294, "open_by_handle_at": 265, "name_to_handle_at": 264, "acct": 89,
        "swapon": 224, "swapoff": 225, "reboot": 142, "personality": 92}),
}

DENIED = tuple(n for n in _ARCHES["x86_64"][2] if n not in ("clone", "clone3"))


def _insn(code: int, k: int, jt: int = 0, jf: int = 0) -> bytes:
    return struct.pack("=HBBI", code, jt, jf, k)


def program(machine: str | None = None) -> bytes | None:
    """The filter for this machine's architecture (``None`` where there is no table for it)."""
    machine = machine or platform.machine()
    if machine not in _ARCHES:
        return None
    arch, x32, nrs = _ARCHES[machine]
    eperm, enosys = _ERRNO | errno.EPERM, _ERRNO | errno.ENOSYS
    out = [_insn(_LD_W_ABS, _ARCH), _insn(_JEQ_K, arch, 1, 0), _insn(_RET_K, _KILL_PROCESS),
           _insn(_LD_W_ABS, _NR)]
    if x32 is not None:
        out += [_insn(_JGE_K, x32, 0, 1), _insn(_RET_K, _KILL_PROCESS)]
    for name in DENIED:
        out += [_insn(_JEQ_K, nrs[name], 0, 1), _insn(_RET_K, eperm)]
    out += [_insn(_JEQ_K, nrs["clone3"], 0, 1), _insn(_RET_K, enosys)]
    # clone: refuse namespace flags (the low 32 bits of the first argument hold them on both arches)
    out += [_insn(_JEQ_K, nrs["clone"], 0, 3), _insn(_LD_W_ABS, _ARG0), _insn(_JSET_K, CLONE_NAMESPACES, 0, 1),
            _insn(_RET_K, eperm), _insn(_RET_K, _ALLOW)]
    return b"".join(out)
