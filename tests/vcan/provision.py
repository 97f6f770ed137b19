#!/usr/bin/env python3
"""Fetch what the vcan suite needs into a cache directory, without touching the system.

- A User-Mode Linux kernel with its CAN modules (can, can-raw, can-dev, vcan), from Debian.
  Debian bookworm's 6.1 and trixie's 6.12 kernels die at their first user process on hosts
  whose XSAVE area is larger than plain AVX (AVX-512, AMX: "ptrace set fp regs failed,
  errno = 14"); testing/unstable's kernel (7.x) sizes the area from the host. That kernel
  links against a newer glibc than bookworm's, so the suite's glibc comes along and the
  kernel's interpreter is pointed at it with patchelf (running it through ld.so directly
  would move the binary and break UML's memory layout).
- can-utils (candump, canbusload) for the host's own Debian release.
- A Python virtual environment with python-can and canopen (the independent CANopen stack of
  the interoperation tests), patchelf, and mcap (the independent MCAP reader of the walk
  tests; `--python-only` provisions just this environment).

Every download is verified: the suite's InRelease signature by gpgv against the host's Debian
archive keyring, Packages.xz by its SHA256 in InRelease, each .deb by its SHA256 in
Packages.xz. Prints shell assignments (UML=..., MODULES=..., ...) for the harness to eval.
"""

import argparse
import hashlib
import lzma
import os
import pathlib
import shutil
import subprocess
import sys
import urllib.request
import venv

MIRROR = os.environ.get("HEXAPOD_DEBIAN_MIRROR", "http://deb.debian.org/debian")
KEYRING = "/usr/share/keyrings/debian-archive-keyring.gpg"
# Suites searched, in order, for a kernel that runs on large-XSAVE hosts.
UML_SUITES = os.environ.get("HEXAPOD_UML_SUITES", "testing unstable").split()
UML_MIN_MAJOR = 7
# mcap (with the decompressors it reads chunks with) is the independent reader of the walk
# tests' recordings (tests/walk/run); foxglove-schemas-protobuf (Foxglove's published classes)
# the independent decoder of the bulk keys, from recordings and live over eclipse-zenoh (the
# zenoh crate's version).
PYTHON_PACKAGES = [
    "python-can==4.6.1",
    "canopen==2.4.1",
    "patchelf==0.17.2.4",
    "mcap==1.6.0",
    "zstandard==0.26.0",
    "lz4==4.4.5",
    "eclipse-zenoh==1.10.2",
    "foxglove-schemas-protobuf==0.4.0",
    # The independent Foxglove WebSocket client of `hexapod view` (tests/walk/read_view.py).
    "websockets==15.0.1",
    "protobuf==7.37.1",
]


class ProvisionError(Exception):
    pass


def log(message):
    print(f"vcan provision: {message}", file=sys.stderr, flush=True)


def fetch(url, dest):
    tmp = dest.with_suffix(dest.suffix + ".part")
    try:
        with urllib.request.urlopen(url, timeout=60) as response, open(tmp, "wb") as out:
            shutil.copyfileobj(response, out)
    except OSError as e:
        raise ProvisionError(f"download of {url} failed: {e}") from e
    tmp.replace(dest)


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Suite:
    """One Debian suite's signed package index (main, amd64)."""

    def __init__(self, name, cache):
        self.name = name
        self.dir = cache / "debian" / name
        self.dir.mkdir(parents=True, exist_ok=True)
        self._packages = None

    def _release(self):
        inrelease = self.dir / "InRelease"
        fetch(f"{MIRROR}/dists/{self.name}/InRelease", inrelease)
        release = self.dir / "Release"
        if not shutil.which("gpgv"):
            raise ProvisionError("gpgv is needed to verify Debian's InRelease (package gpgv)")
        r = subprocess.run(
            ["gpgv", "--keyring", KEYRING, "--output", str(release), str(inrelease)],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            raise ProvisionError(f"{self.name} InRelease: bad signature: {r.stderr.strip()}")
        return release.read_text()

    def packages(self):
        if self._packages is not None:
            return self._packages
        release = self._release()
        want = None
        in_sha256 = False
        for line in release.splitlines():
            if not line.startswith(" "):
                in_sha256 = line.startswith("SHA256:")
                continue
            if in_sha256:
                digest, _size, name = line.split()
                if name == "main/binary-amd64/Packages.xz":
                    want = digest
        if want is None:
            raise ProvisionError(f"{self.name} Release lists no main/binary-amd64/Packages.xz")
        index = self.dir / "Packages.xz"
        fetch(f"{MIRROR}/dists/{self.name}/main/binary-amd64/Packages.xz", index)
        if sha256(index) != want:
            raise ProvisionError(f"{self.name} Packages.xz: SHA256 does not match InRelease")
        stanzas = {}
        for stanza in lzma.decompress(index.read_bytes()).decode().split("\n\n"):
            fields = {}
            for line in stanza.splitlines():
                if line and not line.startswith(" ") and ":" in line:
                    k, v = line.split(":", 1)
                    fields[k] = v.strip()
            if "Package" in fields:
                stanzas[fields["Package"]] = fields
        self._packages = stanzas
        return stanzas

    def unpack(self, package, dest):
        """Download, verify and unpack `package` into `dest` (once per version)."""
        fields = self.packages().get(package)
        if fields is None:
            raise ProvisionError(f"{self.name} has no package {package}")
        stamp = dest / f".{package}.version"
        if stamp.exists() and stamp.read_text() == fields["Version"]:
            return fields["Version"]
        deb = self.dir / pathlib.Path(fields["Filename"]).name
        if not deb.exists() or sha256(deb) != fields["SHA256"]:
            log(f"downloading {package} {fields['Version']} ({self.name})")
            fetch(f"{MIRROR}/{fields['Filename']}", deb)
            if sha256(deb) != fields["SHA256"]:
                raise ProvisionError(f"{deb.name}: SHA256 does not match {self.name}'s index")
        dest.mkdir(parents=True, exist_ok=True)
        subprocess.run(["dpkg-deb", "-x", str(deb), str(dest)], check=True)
        stamp.write_text(fields["Version"])
        return fields["Version"]


def host_codename():
    for line in pathlib.Path("/etc/os-release").read_text().splitlines():
        if line.startswith("VERSION_CODENAME="):
            return line.split("=", 1)[1].strip('"')
    raise ProvisionError("/etc/os-release has no VERSION_CODENAME (not a Debian host?)")


def provision_python(cache):
    env_dir = cache / "venv"
    stamp = env_dir / ".packages"
    wanted = "\n".join(PYTHON_PACKAGES)
    if not (stamp.exists() and stamp.read_text() == wanted):
        log(f"creating {env_dir} with {', '.join(PYTHON_PACKAGES)}")
        venv.create(env_dir, with_pip=True, clear=True)
        subprocess.run(
            [str(env_dir / "bin" / "pip"), "install", "--quiet", *PYTHON_PACKAGES],
            check=True,
        )
        stamp.write_text(wanted)
    return env_dir


def provision_kernel(cache, patchelf):
    last_error = None
    for name in UML_SUITES:
        suite = Suite(name, cache)
        try:
            fields = suite.packages().get("user-mode-linux")
        except ProvisionError as e:
            last_error = e
            continue
        if fields is None or int(fields["Version"].split(".")[0]) < UML_MIN_MAJOR:
            last_error = ProvisionError(f"{name}: no user-mode-linux >= {UML_MIN_MAJOR}")
            continue
        root = cache / "uml" / name
        version = suite.unpack("user-mode-linux", root)
        suite.unpack("libc6", root)
        libdir = root / "usr" / "lib" / "x86_64-linux-gnu"
        kernel = cache / "uml" / f"linux-{name}.uml"
        stamp = kernel.with_suffix(".version")
        if not (kernel.exists() and stamp.exists() and stamp.read_text() == version):
            shutil.copy(root / "usr" / "bin" / "linux.uml", kernel)
            subprocess.run(
                [
                    str(patchelf),
                    "--set-interpreter",
                    str(libdir / "ld-linux-x86-64.so.2"),
                    "--set-rpath",
                    str(libdir),
                    str(kernel),
                ],
                check=True,
            )
            stamp.write_text(version)
        modules = sorted((root / "usr" / "lib" / "uml" / "modules").iterdir())
        if not modules:
            raise ProvisionError(f"user-mode-linux {version} ships no modules")
        return kernel, modules[-1] / "kernel", version
    raise ProvisionError(f"no usable User-Mode Linux kernel: {last_error}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", required=True, type=pathlib.Path)
    parser.add_argument("--no-kernel", action="store_true", help="host has vcan: skip UML")
    parser.add_argument(
        "--python-only", action="store_true", help="only the virtual environment (walk tests)"
    )
    args = parser.parse_args()
    cache = args.cache.resolve()
    cache.mkdir(parents=True, exist_ok=True)
    try:
        env_dir = provision_python(cache)
        if args.python_only:
            print(f"VENV='{env_dir}'")
            return 0
        host = Suite(host_codename(), cache)
        utils = cache / "can-utils"
        host.unpack("can-utils", utils)
        out = {
            "VENV": env_dir,
            "CANDUMP": utils / "usr" / "bin" / "candump",
            "CANBUSLOAD": utils / "usr" / "bin" / "canbusload",
        }
        if not args.no_kernel:
            kernel, modules, version = provision_kernel(cache, env_dir / "bin" / "patchelf")
            out.update({"UML": kernel, "UML_MODULES": modules, "UML_VERSION": version})
    except (ProvisionError, subprocess.CalledProcessError) as e:
        print(f"vcan provision: {e}", file=sys.stderr)
        return 1
    for k, v in out.items():
        print(f"{k}='{v}'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
