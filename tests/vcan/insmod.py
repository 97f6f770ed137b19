#!/usr/bin/env python3
"""insmod without kmod: load each kernel module file given through finit_module(2)."""

import ctypes
import os
import sys

SYS_FINIT_MODULE = {"x86_64": 313, "aarch64": 273}[os.uname().machine]
EEXIST = 17


def main():
    libc = ctypes.CDLL(None, use_errno=True)
    for path in sys.argv[1:]:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            if libc.syscall(SYS_FINIT_MODULE, fd, b"", 0) != 0:
                err = ctypes.get_errno()
                if err != EEXIST:
                    print(f"insmod {path}: {os.strerror(err)}", file=sys.stderr)
                    return 1
        finally:
            os.close(fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
