#!/usr/bin/env python3
"""Checks docker/Dockerfile's from-source `build` stage in seconds, without running it.

    source_stage.py DOCKERFILE WORKDIR

docker/test.sh runs this when it builds the image from programs already built (BIPED_PREBUILT),
so that the way users build the image is still checked for what most often breaks it:

- the files the stage copies to its WORKDIR, copied alone into WORKDIR (from the repository root, this
  script's parent's parent), configure with the stage's own `cmake -S` options: a folder the
  build needs but the stage does not copy fails here;
- every target the stage builds (its `--target` list, build arguments at their defaults) exists
  in that configuration;
- every package the stage's `apt-get install` names has an install candidate here (on Debian 12,
  the image's base; skipped elsewhere).

It does not compile or run the core tests (scripts/test does both on its own build, with the
same Debian 12 packages), nor fetch anything. The stage is read as this Dockerfile writes it:
`COPY SRC... DEST` from the context to the same relative paths, ARG defaults, one RUN with
`apt-get install`, one with `cmake -S`.
"""
import os
import re
import shlex
import shutil
import subprocess
import sys

STAGE = "build"
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fail(message):
    print(f"source_stage.py: {message}", file=sys.stderr)
    sys.exit(1)


def instructions(path):
    """(keyword, rest) for each instruction, continuation lines joined, comments dropped."""
    out, pending = [], ""
    with open(path, encoding="utf-8") as f:
        for line in f:
            stripped = line.strip()
            if stripped.startswith("#") or (not stripped and not pending):
                continue
            if stripped.endswith("\\"):
                pending += stripped[:-1] + " "
                continue
            text = pending + stripped
            pending = ""
            keyword, _, rest = text.partition(" ")
            out.append((keyword.upper(), rest.strip()))
    return out


def expand(text, args):
    """${X}, ${X:-word} and $X with the build arguments' defaults; other names stay as they are."""
    def value(match):
        name, default = match.group(1) or match.group(3), match.group(2)
        if name not in args:
            return match.group(0)
        if default is not None and not args[name]:
            return default
        return args[name]
    return re.sub(r"\$\{(\w+)(?::-([^}]*))?\}|\$(\w+)", value, text)


def words(text):
    lexer = shlex.shlex(text, posix=True, punctuation_chars=";&|")
    lexer.whitespace_split = True
    return list(lexer)


def after(tokens, start):
    """The words after tokens[start] up to the next shell operator."""
    out = []
    for token in tokens[start + 1:]:
        if token in (";", "&&", "||", "|"):
            break
        out.append(token)
    return out


def read_stage(dockerfile):
    args, copies, packages, options, targets = {}, [], [], [], []
    in_stage = False
    for keyword, rest in instructions(dockerfile):
        if keyword == "FROM":
            in_stage = re.search(rf"\bAS\s+{STAGE}$", rest, re.IGNORECASE) is not None
            continue
        if not in_stage:
            continue
        if keyword == "ARG":
            name, _, default = rest.partition("=")
            args[name] = (words(default) or [""])[0] if default else ""
        elif keyword == "COPY" and not rest.startswith("--"):
            # the sources go to the WORKDIR; a tree given as PREBUILT (by default docker/prebuilt/,
            # which must exist) to /out
            *sources, destination = words(expand(rest, args))
            for source in sources:
                if not os.path.exists(os.path.join(REPO, source)):
                    fail(f"the `{STAGE}` stage copies {source}, which is not in the repository")
            if not destination.startswith("/"):
                copies += sources
        elif keyword == "RUN":
            tokens = words(expand(rest, args))
            for i, token in enumerate(tokens):
                if token == "install" and i > 0 and tokens[i - 1] == "apt-get":
                    packages += [t for t in after(tokens, i) if not t.startswith("-")]
                elif token == "-S" and i > 0 and tokens[i - 1] == "cmake":
                    options += [t for t in after(tokens, i) if t.startswith("-D")]
                elif token == "--target":
                    targets += after(tokens, i)
    if not (copies and packages and options and targets):
        fail(f"cannot read the `{STAGE}` stage of {dockerfile} (copies {copies}, packages "
             f"{packages}, cmake options {options}, targets {targets}): update this script")
    return copies, packages, options, targets


def main():
    if len(sys.argv) != 3:
        fail(__doc__.strip().splitlines()[2].strip())
    dockerfile, work = sys.argv[1], sys.argv[2]
    copies, packages, options, targets = read_stage(dockerfile)

    # the stage's sources alone, as its COPY lines lay them out under its WORKDIR
    src, build = os.path.join(work, "src"), os.path.join(work, "build")
    shutil.rmtree(work, ignore_errors=True)
    os.makedirs(src)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "node_modules")
    for source in copies:
        origin = os.path.join(REPO, source)
        if os.path.isdir(origin):
            shutil.copytree(origin, os.path.join(src, source), ignore=ignore, dirs_exist_ok=True)
        else:
            shutil.copy2(origin, os.path.join(src, source))

    configure = ["cmake", "-S", src, "-B", build, "-G", "Unix Makefiles", *options]
    result = subprocess.run(configure, capture_output=True, text=True)
    if result.returncode != 0:
        print(result.stdout[-3000:], result.stderr[-3000:], sep="\n", file=sys.stderr)
        fail(f"the `{STAGE}` stage's sources ({' '.join(copies)}) do not configure alone with "
             f"{' '.join(options)}")
    listed = subprocess.run(["cmake", "--build", build, "--target", "help"],
                            capture_output=True, text=True, check=True).stdout
    known = {line[4:].split()[0] for line in listed.splitlines() if line.startswith("... ")}
    missing = [t for t in targets if t not in known]
    if missing:
        fail(f"the `{STAGE}` stage builds targets that do not exist: {' '.join(missing)}")

    os_release = {}
    with open("/etc/os-release", encoding="utf-8") as f:
        for line in f:
            key, _, value = line.strip().partition("=")
            os_release[key] = value.strip('"')
    if (os_release.get("ID"), os_release.get("VERSION_ID")) == ("debian", "12"):
        # one call: each `apt-cache` loads the whole package cache
        policy = subprocess.run(["apt-cache", "policy", *packages],
                                capture_output=True, text=True).stdout
        candidates, package = {}, None
        for line in policy.splitlines():
            if not line.startswith(" ") and line.endswith(":"):
                package = line[:-1]
            elif package and line.strip().startswith("Candidate:"):
                candidates[package] = line.split(":", 1)[1].strip()
        unknown = [p for p in packages if candidates.get(p, "(none)") == "(none)"]
        if unknown:
            fail(f"the `{STAGE}` stage installs packages Debian 12 does not offer here: "
                 f"{' '.join(unknown)}")
        apt_note = f"its {len(packages)} packages have install candidates"
    else:
        apt_note = "its packages not checked (this machine is not Debian 12)"
    print(f"=== docker/test.sh: from-source stage (not run): {' '.join(copies)} configure alone "
          f"with {' '.join(options)}; its {len(targets)} targets exist; {apt_note}")


if __name__ == "__main__":
    main()
