"""Checks of deploy/ that no linter does, run by deploy/check.sh in its venv.

  check.py names SERVER_HELP WEARABLE_HELP
      Every flag (--foo) and environment variable (RETROLOC_FOO) that
      deploy/ gives a retroloc binary is one that binary accepts, read from
      the binaries' own --help (clap prints `--flag <X>` and
      `[env: RETROLOC_X=]`). One line per unknown name, naming the file.

  check.py image
      The Dockerfile copies Cargo.toml, Cargo.lock and every workspace
      member (cargo loads them all), and Dockerfile.dockerignore lets each
      thing it copies into the build context.

  check.py nginx
      crossplane parses nginx.conf strictly: unknown directives, directives
      out of their context, wrong argument counts. The entries of blocks
      that hold values rather than directives (map, geo, types,
      split_clients) are not taken for unknown directives.

Exit 1 on any failure.
"""

from __future__ import annotations

import re
import shlex
import sys
import tomllib
from pathlib import Path

import yaml

DEPLOY = Path(__file__).resolve().parent
ROOT = DEPLOY.parent

# Read by retroloc-server's main.rs itself, not by clap, so not in --help:
# RUST_LOG (tracing's EnvFilter) and RETROLOC_LOG_FORMAT (json for JSON lines).
SERVER_EXTRA_ENV = {"RUST_LOG", "RETROLOC_LOG_FORMAT"}

FLAG_LINE = re.compile(r"^\s*(?:-[A-Za-z], )?(--[a-z0-9][a-z0-9-]*)")
HELP_ENV = re.compile(r"\[env: ([A-Za-z_][A-Za-z0-9_]*)")
FLAG = re.compile(r"(?<![\w-])--[a-z0-9][a-z0-9-]*")
RETROLOC_NAME = re.compile(r"\bRETROLOC_[A-Z0-9_]+\b")
ASSIGNMENT = re.compile(r"^\s*#?\s*([A-Za-z_][A-Za-z0-9_]*)=(.*)$")

failures: list[str] = []


def fail(path: Path, message: str) -> None:
    failures.append(f"{rel(path)}: {message}")


def rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


class Binary:
    """What one binary accepts, from its --help."""

    def __init__(self, name: str, help_text: str, extra_env: set[str]):
        self.name = name
        self.flags = {m.group(1) for line in help_text.splitlines() if (m := FLAG_LINE.match(line))}
        self.env = set(HELP_ENV.findall(help_text)) | extra_env
        if "--help" not in self.flags or not self.env:
            raise SystemExit(f"cannot read the flags of {name} from its --help output")

    def check_flags(self, path: Path, where: str, text: str) -> None:
        for flag in FLAG.findall(text):
            if flag not in self.flags:
                fail(path, f"{where}: {flag} is not a flag of {self.name}")

    def check_env(self, path: Path, where: str, name: str) -> None:
        if name not in self.env:
            fail(path, f"{where}: {name} is not an environment variable of {self.name}")


def env_file_assignments(path: Path) -> list[tuple[int, str, str]]:
    """NAME=VALUE lines, commented-out examples (#NAME=...) included."""
    out = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if m := ASSIGNMENT.match(line):
            out.append((number, m.group(1), m.group(2)))
    return out


def words(value) -> str:
    if value is None:
        return ""
    if isinstance(value, list):
        return " ".join(str(v) for v in value)
    return str(value)


# -- the Dockerfile ---------------------------------------------------------


def dockerfile_instructions(path: Path) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined."""
    out, current = [], ""
    for line in path.read_text().splitlines():
        stripped = line.strip()
        # Comments and blank lines, also between continuation lines.
        if not stripped or stripped.startswith("#"):
            continue
        part = stripped.rstrip("\\").strip()
        current = f"{current} {part}" if current else part
        if not stripped.endswith("\\"):
            keyword, _, rest = current.partition(" ")
            out.append((keyword.upper(), rest.strip()))
            current = ""
    return out


def check_dockerfile(server: Binary) -> None:
    path = DEPLOY / "Dockerfile"
    instructions = dockerfile_instructions(path)
    stages = sum(1 for keyword, _ in instructions if keyword == "FROM")
    stage = 0
    for keyword, rest in instructions:
        if keyword == "FROM":
            stage += 1
        # The final stage runs the server; a builder stage's environment is
        # cargo's (but a RETROLOC_* name there is checked all the same).
        final = stage == stages
        if keyword == "ENV":
            for item in shlex.split(rest):
                name = item.partition("=")[0]
                if final or name.startswith("RETROLOC_"):
                    server.check_env(path, "ENV", name)
        if keyword in ("ENTRYPOINT", "CMD") and final:
            server.check_flags(path, keyword, rest)


# -- compose.yaml -----------------------------------------------------------


def compose_binary(service: dict, server: Binary) -> Binary | None:
    build = service.get("build")
    dockerfile = build.get("dockerfile", "") if isinstance(build, dict) else ""
    image = str(service.get("image", ""))
    if dockerfile.endswith("deploy/Dockerfile") or image.startswith("retroloc-server"):
        return server
    return None


def check_compose(server: Binary) -> None:
    path = DEPLOY / "compose.yaml"
    text = path.read_text()
    doc = yaml.safe_load(text)
    services = doc.get("services") or {}
    if not any(compose_binary(s, server) for s in services.values()):
        fail(path, "no service runs the retroloc-server image")
    for name, service in services.items():
        binary = compose_binary(service, server)
        environment = service.get("environment") or {}
        if isinstance(environment, list):
            environment = dict(item.partition("=")[::2] for item in environment)
        where = f"service {name!r}"
        if binary is None:
            for key in environment:
                if RETROLOC_NAME.fullmatch(key):
                    fail(path, f"{where}: {key} is given to a service that is not retroloc-server")
            continue
        for key in environment:
            binary.check_env(path, f"{where} environment", key)
        for field in ("command", "entrypoint"):
            binary.check_flags(path, f"{where} {field}", words(service.get(field)))
        env_files = service.get("env_file") or []
        for entry in env_files if isinstance(env_files, list) else [env_files]:
            file_name = entry["path"] if isinstance(entry, dict) else entry
            env_path = (DEPLOY / file_name).resolve()
            if not env_path.exists():
                fail(path, f"{where}: env_file {file_name} does not exist")
                continue
            for number, key, value in env_file_assignments(env_path):
                binary.check_env(env_path, f"line {number}", key)
    # Every ${VARIABLE} of the file is in env.example (Compose reads them
    # from deploy/.env), and env.example has nothing that is not used.
    example = DEPLOY / "env.example"
    used = set(re.findall(r"\$\{([A-Za-z_][A-Za-z0-9_]*)", text))
    defined = {key for _, key, _ in env_file_assignments(example)}
    for name in sorted(used - defined):
        fail(path, f"${{{name}}} is not in {rel(example)}")
    for name in sorted(defined - used):
        fail(example, f"{name} is not used by {rel(path)}")


# -- systemd units and their environment files ------------------------------


def unit_settings(path: Path) -> list[tuple[int, str, str]]:
    out = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, _, value = line.partition("=")
            out.append((number, key.strip(), value.strip()))
    return out


def check_units(binaries: dict[str, Binary]) -> None:
    units = sorted((DEPLOY / "systemd").glob("*.service"))
    if not units:
        fail(DEPLOY / "systemd", "no unit files")
    for path in units:
        settings = unit_settings(path)
        exec_start = [(n, v) for n, k, v in settings if k == "ExecStart"]
        if len(exec_start) != 1:
            fail(path, "expected exactly one ExecStart=")
            continue
        number, command = exec_start[0]
        program = Path(shlex.split(command)[0].lstrip("-@:+!")).name
        binary = binaries.get(program)
        if binary is None:
            fail(path, f"line {number}: ExecStart runs {program}, not a retroloc binary")
            continue
        binary.check_flags(path, f"line {number} ExecStart", command)
        referenced = set(re.findall(r"\$\{?([A-Za-z_][A-Za-z0-9_]*)", command))
        for n, key, value in settings:
            if key == "Environment":
                for item in shlex.split(value):
                    binary.check_env(path, f"line {n} Environment", item.partition("=")[0])
        defined = set()
        for n, key, value in settings:
            if key != "EnvironmentFile":
                continue
            env_path = DEPLOY / "systemd" / Path(value.lstrip("-")).name
            if not env_path.exists():
                fail(path, f"line {n}: {value} has no example {rel(env_path)}")
                continue
            for line, name, content in env_file_assignments(env_path):
                defined.add(name)
                if name not in referenced:
                    binary.check_env(env_path, f"line {line}", name)
                # A variable that ExecStart uses expands into its arguments.
                binary.check_flags(env_path, f"line {line} {name}", content)
        for name in sorted(referenced - defined):
            fail(path, f"ExecStart uses ${name}, which its environment file does not set")


# -- Kubernetes manifests ---------------------------------------------------


def check_k8s(server: Binary) -> None:
    files = sorted((DEPLOY / "k8s").rglob("*.yaml"))
    docs = [(path, doc) for path in files for doc in yaml.safe_load_all(path.read_text()) if doc]
    sources = {}
    for path, doc in docs:
        if doc.get("kind") in ("ConfigMap", "Secret"):
            keys = set(doc.get("data") or {}) | set(doc.get("stringData") or {})
            sources[(doc["kind"], doc["metadata"]["name"])] = (path, keys)
    containers_seen = 0
    for path, doc in docs:
        spec = doc.get("spec") or {}
        pod = spec.get("template", {}).get("spec") if "template" in spec else None
        if doc.get("kind") == "Pod":
            pod = spec
        if not pod:
            continue
        for container in (pod.get("containers") or []) + (pod.get("initContainers") or []):
            if "retroloc-server" not in str(container.get("image", "")):
                for env in container.get("env") or []:
                    if RETROLOC_NAME.fullmatch(env["name"]):
                        fail(path, f"container {container['name']!r}: {env['name']} outside retroloc-server")
                continue
            containers_seen += 1
            where = f"{doc['kind']} {doc['metadata']['name']} container {container['name']!r}"
            for field in ("command", "args"):
                server.check_flags(path, f"{where} {field}", words(container.get(field)))
            for env in container.get("env") or []:
                server.check_env(path, f"{where} env", env["name"])
            for source in container.get("envFrom") or []:
                prefix = source.get("prefix", "")
                for kind, ref in (("ConfigMap", "configMapRef"), ("Secret", "secretRef")):
                    if ref not in source:
                        continue
                    name = source[ref]["name"]
                    if (kind, name) not in sources:
                        fail(path, f"{where}: envFrom {kind} {name} is not in deploy/k8s")
                        continue
                    source_path, keys = sources[(kind, name)]
                    for key in sorted(keys):
                        server.check_env(source_path, f"{kind} {name} (envFrom of {where})", prefix + key)
    if not containers_seen:
        fail(DEPLOY / "k8s", "no container runs the retroloc-server image")


# -- every file: RETROLOC_* names ------------------------------------------


def check_all_names(binaries: dict[str, Binary]) -> None:
    known = set().union(*(b.env for b in binaries.values()))
    paths = [DEPLOY / "Dockerfile", DEPLOY / "compose.yaml", DEPLOY / "env.example", DEPLOY / "README.md"]
    paths += sorted((DEPLOY / "systemd").iterdir()) + sorted((DEPLOY / "k8s").rglob("*.yaml"))
    for path in paths:
        if not path.exists():
            fail(path, "missing")
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for name in RETROLOC_NAME.findall(line):
                if name not in known:
                    fail(path, f"line {number}: {name} is read by no retroloc binary")


def names(server_help: str, wearable_help: str) -> None:
    server = Binary("retroloc-server", Path(server_help).read_text(), SERVER_EXTRA_ENV)
    wearable = Binary("retroloc-wearable", Path(wearable_help).read_text(), set())
    binaries = {b.name: b for b in (server, wearable)}
    check_dockerfile(server)
    check_compose(server)
    check_units(binaries)
    check_k8s(server)
    check_all_names(binaries)
    print(
        f"retroloc-server: {len(server.flags)} flags, {len(server.env)} environment variables; "
        f"retroloc-wearable: {len(wearable.flags)} flags, {len(wearable.env)} environment variables"
    )


# -- the image's build context ---------------------------------------------


def image() -> None:
    path = DEPLOY / "Dockerfile"
    sources = set()
    for keyword, rest in dockerfile_instructions(path):
        if keyword != "COPY" or "--from=" in rest:
            continue
        parts = [p for p in shlex.split(rest) if not p.startswith("--")]
        sources.update(p.rstrip("/") for p in parts[:-1])
    members = tomllib.loads((ROOT / "Cargo.toml").read_text())["workspace"]["members"]
    for needed in ["Cargo.toml", "Cargo.lock", *members]:
        if needed not in sources:
            fail(path, f"does not COPY {needed} (cargo loads every workspace member)")
    ignore = DEPLOY / "Dockerfile.dockerignore"
    allowed = {line.strip()[1:].rstrip("/") for line in ignore.read_text().splitlines() if line.strip().startswith("!")}
    for source in sorted(sources - allowed):
        fail(ignore, f"keeps {source} out of the build context, but the Dockerfile copies it")
    for source in sorted(sources):
        if not (ROOT / source).exists():
            fail(path, f"copies {source}, which does not exist")
    print(f"the Dockerfile copies {', '.join(sorted(sources))}")


# -- nginx.conf -------------------------------------------------------------

VALUE_BLOCKS = {"map", "geo", "types", "split_clients", "match"}


def nginx() -> None:
    import crossplane

    path = DEPLOY / "nginx.conf"
    value_lines = set()

    def walk(block: list[dict], in_values: bool) -> None:
        for directive in block:
            if in_values:
                value_lines.add(directive["line"])
            walk(directive.get("block") or [], directive["directive"] in VALUE_BLOCKS)

    loose = crossplane.parse(str(path), single=True)
    for config in loose["config"]:
        walk(config["parsed"], False)
    strict = crossplane.parse(str(path), single=True, strict=True)
    errors = loose["errors"] + [
        e
        for e in strict["errors"]
        if not (e["error"].startswith("unknown directive") and e["line"] in value_lines)
    ]
    seen = set()
    for error in errors:
        key = (error["line"], error["error"])
        if key not in seen:
            seen.add(key)
            fail(path, f"line {error['line']}: {error['error']}")
    count = sum(1 for _ in _directives(loose))
    print(f"nginx.conf: {count} directives parsed")


def _directives(payload: dict):
    stack = [d for config in payload["config"] for d in config["parsed"]]
    while stack:
        directive = stack.pop()
        yield directive
        stack.extend(directive.get("block") or [])


def main(argv: list[str]) -> int:
    if argv[1:2] == ["names"] and len(argv) == 4:
        names(argv[2], argv[3])
    elif argv[1:] == ["image"]:
        image()
    elif argv[1:] == ["nginx"]:
        nginx()
    else:
        print(__doc__, file=sys.stderr)
        return 2
    for line in failures:
        print(f"FAIL {line}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
