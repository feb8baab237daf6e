"""The deployment artefacts in ``deploy/``, checked offline: Kubernetes manifests, compose file, lock file.

The manifests are validated against the Kubernetes JSON schemas that ``kubernetes-validate`` bundles, in
strict mode: an unknown or misspelt field is an error (``kubectl apply`` would drop it without a word). A
schema-valid set can still serve nothing (a Service whose selector matches no pod, a probe on a port the
container does not open, an autoscaler aimed at a Deployment that does not exist), so the cross-references
are checked too, and each of those checks is also run on a deliberately broken copy to show that it notices.
"""

from __future__ import annotations

import copy
import json
import re
import shlex
import tomllib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import kubernetes_validate
import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
K8S_DIR = DEPLOY / "k8s"
KUSTOMIZATION = K8S_DIR / "kustomization.yaml"
COMPOSE = DEPLOY / "compose.yaml"
LOCK = DEPLOY / "requirements.lock"
DOCKERFILE = DEPLOY / "Dockerfile"

# An older release still run by managed clusters, and the newest that kubernetes-validate bundles: the
# manifests use nothing newer than the former and nothing the latter removed.
K8S_VERSIONS = ("1.30", "1.37")

# The platform the lock is compiled for (the image: python:3.11-slim on x86_64), as PEP 508 marker values.
LOCK_TARGET = {
    "python_version": "3.11",
    "sys_platform": "linux",
    "platform_system": "Linux",
    "platform_machine": "x86_64",
    "os_name": "posix",
    "implementation_name": "cpython",
    "platform_python_implementation": "CPython",
}

EXPECTED_PROBE_PATHS = {"startupProbe": "/healthz", "livenessProbe": "/healthz", "readinessProbe": "/readyz"}

Manifest = dict[str, Any]
Manifests = dict[str, Manifest]


# --- loading ----------------------------------------------------------------------------------------------


def _manifest_files() -> list[Path]:
    return sorted(path for path in K8S_DIR.glob("*.yaml") if path != KUSTOMIZATION)


def _documents(path: Path) -> list[Manifest]:
    return [doc for doc in yaml.safe_load_all(path.read_text()) if doc is not None]


def _manifests() -> Manifests:
    """Every manifest of deploy/k8s by kind (the folder holds one object of each kind)."""
    by_kind: Manifests = {}
    for path in _manifest_files():
        for doc in _documents(path):
            assert doc["kind"] not in by_kind, f"{path.name}: a second {doc['kind']}"
            by_kind[doc["kind"]] = doc
    return by_kind


def _pod_spec(workload: Manifest) -> Manifest:
    return workload["spec"]["template"]["spec"]


def _pod_labels(workload: Manifest) -> dict[str, str]:
    return workload["spec"]["template"]["metadata"].get("labels", {})


def _container(workload: Manifest) -> Manifest:
    (container,) = _pod_spec(workload)["containers"]
    return container


def _container_port(container: Manifest, port: int | str) -> int | None:
    """The container port that ``port`` (a number or a port name) refers to, or None if it opens none."""
    for declared in container.get("ports", []):
        if port in (declared["containerPort"], declared.get("name")):
            return declared["containerPort"]
    return None


def _selects(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return bool(selector) and selector.items() <= labels.items()


# --- cross-reference checks: each returns the problems it finds (empty: none) ----------------------------


def _workload_problems(m: Manifests) -> list[str]:
    problems = []
    deployment, job = m["Deployment"], m["Job"]
    if "matchExpressions" in deployment["spec"]["selector"]:
        problems.append("Deployment selector: matchExpressions are not checked here, use matchLabels")
    if not _selects(deployment["spec"]["selector"].get("matchLabels", {}), _pod_labels(deployment)):
        problems.append("Deployment selector does not match its pod template's labels")
    if _container(job)["image"] != _container(deployment)["image"]:
        problems.append("the migration Job and the Deployment run different images")
    if _container(job).get("command") != ["vlp", "db", "upgrade"]:
        problems.append("the migration Job does not run `vlp db upgrade`")
    command = _container(deployment).get("command", [])
    if command[:2] != ["vlp", "serve"] or "--workers" not in command:
        problems.append("the Deployment does not run `vlp serve --workers N`")
    return problems


def _service_problems(m: Manifests) -> list[str]:
    problems = []
    service, deployment, job = m["Service"], m["Deployment"], m["Job"]
    selector = service["spec"].get("selector", {})
    if not _selects(selector, _pod_labels(deployment)):
        problems.append("Service selector does not match the API pods")
    if _selects(selector, _pod_labels(job)):
        problems.append("Service selector also matches the migration Job's pods")
    for port in service["spec"]["ports"]:
        if _container_port(_container(deployment), port.get("targetPort", port["port"])) is None:
            problems.append(f"Service port {port['port']}: targetPort is no port of the API container")
    return problems


def _autoscaling_problems(m: Manifests) -> list[str]:
    problems = []
    hpa, pdb, deployment = m["HorizontalPodAutoscaler"], m["PodDisruptionBudget"], m["Deployment"]
    target = hpa["spec"]["scaleTargetRef"]
    wanted = {
        "apiVersion": deployment["apiVersion"],
        "kind": "Deployment",
        "name": deployment["metadata"]["name"],
    }
    if {key: target.get(key) for key in wanted} != wanted:
        problems.append(f"HPA scaleTargetRef {target} does not name the Deployment")
    on_cpu = [
        metric for metric in hpa["spec"].get("metrics", []) if metric.get("resource", {}).get("name") == "cpu"
    ]
    if on_cpu and "cpu" not in _container(deployment).get("resources", {}).get("requests", {}):
        problems.append("HPA scales on CPU utilisation, but the API container requests no CPU")
    if not _selects(pdb["spec"]["selector"].get("matchLabels", {}), _pod_labels(deployment)):
        problems.append("PodDisruptionBudget selector does not match the API pods")
    return problems


def _probe_problems(m: Manifests) -> list[str]:
    problems = []
    deployment = m["Deployment"]
    container = _container(deployment)
    listen_port = int(m["ConfigMap"]["data"].get("VLP_PORT", "8000"))
    if _container_port(container, listen_port) is None:
        problems.append(
            f"the service listens on VLP_PORT={listen_port}, which the container does not declare"
        )
    for probe_name, path in EXPECTED_PROBE_PATHS.items():
        http = container.get(probe_name, {}).get("httpGet")
        if http is None:
            problems.append(f"{probe_name}: missing, or not an HTTP probe")
            continue
        if http.get("path") != path:
            problems.append(f"{probe_name} asks {http.get('path')}, not {path}")
        if _container_port(container, http["port"]) != listen_port:
            problems.append(f"{probe_name} port {http['port']} is not the port the service listens on")
    annotations = deployment["spec"]["template"]["metadata"].get("annotations", {})
    if (
        annotations.get("prometheus.io/scrape") != "true"
        or annotations.get("prometheus.io/path") != "/metrics"
    ):
        problems.append("the pod template does not ask Prometheus to scrape /metrics")
    if int(annotations.get("prometheus.io/port", -1)) != listen_port:
        problems.append("prometheus.io/port is not the port the service listens on")
    return problems


def _env_from_problems(m: Manifests) -> list[str]:
    problems = []
    defined = {
        "configMapRef": {doc["metadata"]["name"] for doc in m.values() if doc["kind"] == "ConfigMap"},
        "secretRef": {doc["metadata"]["name"] for doc in m.values() if doc["kind"] == "Secret"},
    }
    for kind in ("Deployment", "Job"):
        sources = _container(m[kind]).get("envFrom", [])
        if not sources:
            problems.append(f"{kind}: no envFrom (its settings and secrets would be missing)")
        for source in sources:
            for ref_kind, names in defined.items():
                if ref_kind in source and source[ref_kind]["name"] not in names:
                    problems.append(
                        f"{kind}: envFrom {ref_kind} {source[ref_kind]['name']!r} is in no manifest"
                    )
    return problems


CROSS_REFERENCE_CHECKS: list[Callable[[Manifests], list[str]]] = [
    _workload_problems,
    _service_problems,
    _autoscaling_problems,
    _probe_problems,
    _env_from_problems,
]


def _cross_reference_problems(m: Manifests) -> list[str]:
    return [problem for check in CROSS_REFERENCE_CHECKS for problem in check(m)]


# --- the Kubernetes manifests -----------------------------------------------------------------------------


@pytest.mark.parametrize("version", K8S_VERSIONS)
@pytest.mark.parametrize("path", _manifest_files(), ids=lambda path: path.name)
def test_manifest_is_valid_against_the_kubernetes_schema(path: Path, version: str) -> None:
    documents = _documents(path)
    assert documents, f"{path.name} holds no manifest"
    for doc in documents:
        # validate() answers the release whose schema it used: the requested one, not an older fallback
        assert kubernetes_validate.validate(doc, version, strict=True) == version


def test_strict_validation_rejects_a_misspelt_field() -> None:
    deployment = copy.deepcopy(_manifests()["Deployment"])
    deployment["spec"]["replica"] = deployment["spec"].pop("replicas")
    with pytest.raises(kubernetes_validate.ValidationError, match="replica"):
        kubernetes_validate.validate(deployment, K8S_VERSIONS[-1], strict=True)


def test_the_folder_holds_every_kind_the_service_needs() -> None:
    assert set(_manifests()) == {
        "ConfigMap",
        "Secret",
        "Job",
        "Deployment",
        "Service",
        "HorizontalPodAutoscaler",
        "PodDisruptionBudget",
    }


def test_kustomization_lists_every_manifest_and_its_image() -> None:
    kustomization = yaml.safe_load(KUSTOMIZATION.read_text())
    assert sorted(kustomization["resources"]) == [path.name for path in _manifest_files()]
    m = _manifests()
    repositories = {_container(m[kind])["image"].rsplit(":", 1)[0] for kind in ("Deployment", "Job")}
    assert {image["name"] for image in kustomization.get("images", [])} == repositories


def test_cross_references_hold() -> None:
    assert _cross_reference_problems(_manifests()) == []


def _set(m: Manifests, path: tuple[str | int, ...], value: Any) -> None:
    node: Any = m
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value


API_CONTAINER = ("Deployment", "spec", "template", "spec", "containers", 0)
BREAKAGES = {
    "deployment selector": (
        ("Deployment", "spec", "selector", "matchLabels", "app.kubernetes.io/component"),
        "worker",
        "Deployment selector",
    ),
    "service selector": (
        ("Service", "spec", "selector", "app.kubernetes.io/component"),
        "migrate",
        "Service selector",
    ),
    "service target port": (("Service", "spec", "ports", 0, "targetPort"), 8080, "targetPort"),
    "hpa target": (
        ("HorizontalPodAutoscaler", "spec", "scaleTargetRef", "name"),
        "vlp-web",
        "scaleTargetRef",
    ),
    "pdb selector": (
        ("PodDisruptionBudget", "spec", "selector", "matchLabels"),
        {"app": "vlp"},
        "PodDisruptionBudget",
    ),
    "readiness path": ((*API_CONTAINER, "readinessProbe", "httpGet", "path"), "/healthz", "readinessProbe"),
    "liveness port": ((*API_CONTAINER, "livenessProbe", "httpGet", "port"), 9000, "livenessProbe"),
    "listen port": (("ConfigMap", "data", "VLP_PORT"), "9000", "VLP_PORT"),
    "config map name": ((*API_CONTAINER, "envFrom", 0, "configMapRef", "name"), "vlp-settings", "envFrom"),
    "secret name": ((*API_CONTAINER, "envFrom", 1, "secretRef", "name"), "vlp-secret", "envFrom"),
    "job image": (
        ("Job", "spec", "template", "spec", "containers", 0, "image"),
        "ghcr.io/vlp-service/vlp-service:0.0.9",
        "different images",
    ),
    "job command": (
        ("Job", "spec", "template", "spec", "containers", 0, "command"),
        ["vlp", "serve"],
        "db upgrade",
    ),
}


@pytest.mark.parametrize("breakage", BREAKAGES)
def test_a_broken_cross_reference_is_reported(breakage: str) -> None:
    """Each check notices the breakage it exists for, so a passing check means something."""
    path, value, expected = BREAKAGES[breakage]
    broken = copy.deepcopy(_manifests())
    _set(broken, path, value)
    problems = _cross_reference_problems(broken)
    assert any(expected in problem for problem in problems), problems


@pytest.mark.parametrize("kind", ["Deployment", "Job"])
def test_pods_run_unprivileged_on_a_read_only_root(kind: str) -> None:
    workload = _manifests()[kind]
    pod, container = _pod_spec(workload), _container(workload)
    assert pod["securityContext"]["runAsNonRoot"] is True
    assert isinstance(pod["securityContext"]["runAsUser"], int) and pod["securityContext"]["runAsUser"] > 0
    security = container["securityContext"]
    assert security["allowPrivilegeEscalation"] is False
    assert security["readOnlyRootFilesystem"] is True
    assert security["capabilities"]["drop"] == ["ALL"]
    # the read-only root leaves /tmp (spooled uploads, temporary files) to a writable emptyDir
    empty_dirs = {volume["name"] for volume in pod.get("volumes", []) if "emptyDir" in volume}
    tmp_mounts = [mount for mount in container.get("volumeMounts", []) if mount["mountPath"] == "/tmp"]
    assert [mount["name"] in empty_dirs for mount in tmp_mounts] == [True]
    for resource in ("cpu", "memory"):
        assert resource in container["resources"]["requests"] and resource in container["resources"]["limits"]


def test_the_image_user_and_port_agree_with_the_pods() -> None:
    """A numeric USER lets the kubelet verify runAsNonRoot; EXPOSE documents the port the probes use."""
    dockerfile = DOCKERFILE.read_text()
    users = re.findall(r"^USER\s+(\S+)", dockerfile, flags=re.MULTILINE)
    assert users, "the image runs as root"
    uid = users[-1].split(":")[0]
    assert uid.isdigit() and int(uid) > 0, f"USER {users[-1]} is not a numeric non-root user"
    m = _manifests()
    for kind in ("Deployment", "Job"):
        assert _pod_spec(m[kind])["securityContext"]["runAsUser"] == int(uid)
    exposed = re.findall(r"^EXPOSE\s+(\d+)", dockerfile, flags=re.MULTILINE)
    assert [int(port) for port in exposed] == [int(m["ConfigMap"]["data"]["VLP_PORT"])]
    assert "--require-hashes" in dockerfile and f"-r {LOCK.relative_to(ROOT)}" in dockerfile


# --- compose ----------------------------------------------------------------------------------------------


def _compose_services() -> dict[str, Manifest]:
    return yaml.safe_load(COMPOSE.read_text())["services"]


def _command(service: Manifest) -> list[str]:
    command = service.get("command", [])
    return shlex.split(command) if isinstance(command, str) else [str(part) for part in command]


def _environment(service: Manifest) -> dict[str, str]:
    environment = service.get("environment", {})
    if isinstance(environment, list):
        return dict(entry.split("=", 1) for entry in environment)
    return {key: str(value) for key, value in environment.items()}


def test_compose_migrates_before_the_api_starts() -> None:
    services = _compose_services()
    api, migrate = services["api"], services["migrate"]
    assert _command(migrate) == ["vlp", "db", "upgrade"]
    # a quoted "no": YAML reads a bare no as false, which compose refuses
    assert migrate["restart"] == "no"
    assert api["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    assert api["depends_on"]["db"]["condition"] == "service_healthy"
    assert api["depends_on"]["redis"]["condition"] == "service_healthy"
    assert migrate["depends_on"]["db"]["condition"] == "service_healthy"
    for name in ("db", "redis"):
        assert services[name]["healthcheck"]["test"], f"{name} has no healthcheck for depends_on to wait on"


def test_compose_runs_replicas_of_the_same_image() -> None:
    services = _compose_services()
    api, migrate = services["api"], services["migrate"]
    assert api["image"] == migrate["image"]
    command = _command(api)
    assert command[:2] == ["vlp", "serve"] and "--workers" in command
    assert int(command[command.index("--workers") + 1]) >= 1
    assert api["deploy"]["replicas"] >= 2
    # replicas cannot share a fixed host port: publish the container port only
    for port in api.get("ports", []):
        assert (":" not in port) if isinstance(port, str) else ("published" not in port), port


def test_compose_urls_name_compose_services() -> None:
    services = _compose_services()
    for name in ("api", "migrate"):
        environment = _environment(services[name])
        for variable in ("VLP_DATABASE_URL", "VLP_BROKER_URL"):
            if variable in environment:
                host = urlsplit(environment[variable]).hostname
                assert host in services, f"{name}: {variable} points at {host}, which is no service"
    assert _environment(services["api"])["VLP_BROKER_URL"].startswith("redis://")


# --- the lock file ----------------------------------------------------------------------------------------


def _lock_entries() -> list[str]:
    """The lock's requirement entries, each with its continuation lines joined, comments dropped."""
    entries, current = [], []
    for line in LOCK.read_text().splitlines():
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        current.append(stripped.removesuffix("\\").strip())
        if not stripped.endswith("\\"):
            entries.append(" ".join(current))
            current = []
    assert not current, "the lock ends inside a continued entry"
    return entries


def _lock_pins() -> dict[str, str]:
    pins = {}
    for entry in _lock_entries():
        requirement = Requirement(entry.split("--hash", 1)[0])
        (specifier,) = requirement.specifier
        pins[canonicalize_name(requirement.name)] = specifier.version
    return pins


def _runtime_requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [Requirement(dependency) for dependency in project["dependencies"]]


def test_every_lock_entry_is_an_exact_pin_with_hashes() -> None:
    entries = _lock_entries()
    assert entries
    names = []
    for entry in entries:
        requirement_text, *hash_options = entry.split("--hash")
        requirement = Requirement(requirement_text)
        names.append(canonicalize_name(requirement.name))
        specifiers = list(requirement.specifier)
        assert [spec.operator for spec in specifiers] == ["=="], f"not an exact pin: {requirement_text}"
        assert "*" not in specifiers[0].version, f"a wildcard pin: {requirement_text}"
        assert hash_options, f"no --hash for {requirement_text}"
        for option in hash_options:
            assert re.fullmatch(r"=sha256:[0-9a-f]{64}", option.strip()), (
                f"{requirement.name}: --hash{option}"
            )
    assert len(names) == len(set(names)), "a package is pinned twice"


def test_lock_pins_every_runtime_dependency_within_its_range() -> None:
    pins = _lock_pins()
    for requirement in _runtime_requirements():
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{requirement.name} (pyproject.toml) is not in {LOCK.name}: regenerate it"
        assert requirement.specifier.contains(pins[name], prereleases=True), (
            f"{name}=={pins[name]} is outside pyproject's {requirement}: regenerate the lock"
        )


def test_lock_holds_what_the_requested_extras_add() -> None:
    """``uvicorn[standard]`` and ``psycopg[binary]`` only help if the lock has what the extra pulls in.

    The extra's requirements are read from the installed distribution's metadata (the test environment
    installs every runtime dependency), evaluated for the lock's platform.
    """
    pins = _lock_pins()
    for requirement in _runtime_requirements():
        for extra in requirement.extras:
            for line in metadata.requires(requirement.name) or []:
                needed = Requirement(line)
                if needed.marker is None or "extra" not in str(needed.marker):
                    continue  # a base requirement, not one of the extra's
                if needed.marker.evaluate({**LOCK_TARGET, "extra": extra}):
                    assert canonicalize_name(needed.name) in pins, (
                        f"{requirement}: {needed.name} is not locked"
                    )


def test_lock_header_command_is_the_documented_one() -> None:
    """deploy/README.md gives the exact command that regenerates the lock: the one its header records."""
    lines = LOCK.read_text().splitlines()
    marker = next(i for i, line in enumerate(lines) if "via the following command" in line)
    command = lines[marker + 1].lstrip("#").strip()
    assert command.startswith(("uv pip compile", "pip-compile")), command
    assert command in (DEPLOY / "README.md").read_text()


def test_dockerfile_cmd_is_an_exec_form_serve() -> None:
    """An exec-form CMD makes ``vlp`` PID 1, so SIGTERM from the orchestrator reaches uvicorn directly."""
    (cmd,) = re.findall(r"^CMD\s+(.+)$", DOCKERFILE.read_text(), flags=re.MULTILINE)
    command = json.loads(cmd)
    assert command[:2] == ["vlp", "serve"] and "--workers" in command
