"""Static checks of deploy/: compose files, Prometheus config, Zenoh configs, k8s manifests.

No Docker or cluster needed: the files are parsed and cross-checked, so that the Kubernetes
manifests run what compose runs (names, images, commands, ports, users, credentials), compose
keeps the properties the issue asks for (scalable actors, two published ports, no root), and
the copies of one config agree. The compose e2e test proves compose itself works.
"""

from __future__ import annotations

import importlib
import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
K8S = DEPLOY / "k8s"
SERVICES = ("learner", "curriculum", "evaluator", "actor")
ROLES = ("learner", "curriculum", "evaluator", "actor", "operator", "edge")


def dotenv() -> dict[str, str]:
    """Return deploy/.env as a dict."""
    pairs = {}
    for line in (DEPLOY / ".env").read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            key, value = line.split("=", 1)
            pairs[key.strip()] = value.strip()
    return pairs


def interpolate(node: Any, env: dict[str, str]) -> Any:
    """Resolve ${VAR} and ${VAR:-default} as compose does, from env only."""
    if isinstance(node, str):

        def sub(m: re.Match[str]) -> str:
            return env.get(m["name"]) or (m["default"] if m["default"] is not None else "")

        return re.sub(r"\$\{(?P<name>\w+)(?::-(?P<default>[^}]*))?\}", sub, node)
    if isinstance(node, list):
        return [interpolate(item, env) for item in node]
    if isinstance(node, dict):
        return {key: interpolate(value, env) for key, value in node.items()}
    return node


def compose(name: str = "compose.yaml") -> dict[str, Any]:
    """Return a compose file parsed (anchors and merge keys resolved) and interpolated."""
    return interpolate(yaml.safe_load((DEPLOY / name).read_text()), dotenv())


def k8s_docs() -> list[dict[str, Any]]:
    """Return every document of every manifest in deploy/k8s (not the kustomization)."""
    return [
        doc
        for path in sorted(K8S.glob("*.yaml"))
        if path.name != "kustomization.yaml"
        for doc in yaml.safe_load_all(path.read_text())
        if doc
    ]


def k8s(kind: str, name: str) -> dict[str, Any]:
    """Return the one k8s object of a kind and name."""
    (found,) = [d for d in k8s_docs() if d["kind"] == kind and d["metadata"]["name"] == name]
    return found


def pod(name: str) -> dict[str, Any]:
    """Return the pod spec of a Deployment."""
    return k8s("Deployment", name)["spec"]["template"]["spec"]


# --- compose ---------------------------------------------------------------------------------


def test_compose_runs_every_service_with_scalable_actors():
    services = compose()["services"]
    assert set(services) == {"router", *SERVICES, "prometheus"}
    actor = services["actor"]
    assert "container_name" not in actor and "ports" not in actor, "actors must scale"
    for name, service in services.items():
        assert service.get("restart") == "unless-stopped", name
        assert "healthcheck" in service, name


def test_every_compose_command_is_a_bobmimic_command_line_that_builds_its_config():
    from services.cli import SERVICES as COMMANDS
    from services.cli import build_parser

    checked = []
    for file in ("compose.yaml", "compose.edge.yaml"):
        for name, service in compose(file)["services"].items():
            command = service.get("command", [])
            if command[:1] and command[0] in SERVICES:  # not the router's zenohd-style flags
                args = build_parser().parse_args(command)
                module = importlib.import_module(f"services.{COMMANDS[command[0]][0]}")
                assert module.config_from_args(args) is not None, (file, name)
                checked.append(command[0])
    assert sorted(checked) == sorted([*SERVICES, "actor"])  # and the edge actors


def test_compose_publishes_only_the_router_and_prometheus():
    published = {name: s["ports"] for name, s in compose()["services"].items() if "ports" in s}
    assert published == {"router": ["0.0.0.0:7447:7447"], "prometheus": ["127.0.0.1:9090:9090"]}


def test_compose_runs_nothing_as_root():
    for name, service in compose()["services"].items():
        user = service.get("user", "")
        assert user and not user.startswith(("0", "root")), name
        assert service.get("read_only") is True and service.get("cap_drop") == ["ALL"], name


def test_compose_actors_are_single_threaded_and_assets_read_only():
    services = compose()["services"]
    env = services["actor"]["environment"]
    assert {env[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")} == {"1"}
    for name in SERVICES:
        assert "../../shared/assets:/assets:ro" in services[name]["volumes"], name
        assert services[name]["environment"]["BOBMIMIC_ASSETS"] == "/assets"


def test_compose_names_volumes_and_gives_each_role_its_credentials():
    doc = compose()
    assert {"runs", "prometheus"} <= set(doc["volumes"])
    assert "runs:/runs" in doc["services"]["learner"]["volumes"]
    for name in SERVICES:
        service = doc["services"][name]
        assert service["environment"]["BOBMIMIC_ZENOH_USER"] == name
        assert service["secrets"] == [{"source": f"{name}-password", "target": "zenoh-password"}]
    # Every secret file compose names is one that make-secrets.sh writes.
    script = (DEPLOY / "make-secrets.sh").read_text()
    assert re.search(r'^ROLES="(.*)"', script, re.M)[1].split() == list(ROLES)
    for secret in doc["secrets"].values():
        stem = Path(secret["file"]).name
        assert stem in {"zenoh-users", "edge-users"} | {f"{r}-password" for r in ROLES}


def test_edge_actors_run_the_main_actor_command_behind_their_own_router():
    main, edge = compose()["services"]["actor"], compose("compose.edge.yaml")["services"]
    assert edge["actor"]["command"] == [
        "--connect=tcp/edge-router:7447" if arg.startswith("--connect") else arg
        for arg in main["command"]
    ]
    assert edge["actor"]["image"] == main["image"]
    assert "ports" not in edge["actor"] and "ports" not in edge["edge-router"]
    assert "--connect" in edge["edge-router"]["command"]
    assert edge["edge-router"]["environment"]["BOBMIMIC_ZENOH_USER"] == "edge"
    assert edge["actor"]["environment"]["BOBMIMIC_SIGNING_KEY"] == ""  # passed through


@pytest.mark.skipif(shutil.which("docker") is None, reason="no docker CLI for `compose config`")
def test_compose_files_validate_with_compose_itself():
    for name in ("compose.yaml", "compose.edge.yaml"):
        done = subprocess.run(
            [str(DEPLOY / "compose.sh"), "-f", str(DEPLOY / name), "config", "-q"],
            capture_output=True,
            text=True,
        )
        if "neither" in done.stderr or done.returncode == 127:
            pytest.skip("no docker compose")
        assert done.returncode == 0, done.stderr


# --- Prometheus and Zenoh configs ------------------------------------------------------------


def test_prometheus_scrapes_every_service_and_finds_actors_by_dns():
    doc = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    jobs = {job["job_name"]: job for job in doc["scrape_configs"]}
    assert set(jobs) == set(SERVICES)
    for name in ("learner", "curriculum", "evaluator"):
        assert jobs[name]["static_configs"] == [{"targets": [f"{name}:9100"]}]
    assert jobs["actor"]["dns_sd_configs"] == [
        {"names": ["actor"], "type": "A", "port": 9100, "refresh_interval": "5s"}
    ]


def test_prometheus_config_passes_promtool():
    promtool = DEPLOY / ".cache" / "prometheus" / "promtool"  # extracted by build.sh
    if not promtool.exists():
        pytest.skip("promtool not extracted yet (deploy/build.sh)")
    done = subprocess.run(
        [str(promtool), "check", "config", str(DEPLOY / "prometheus" / "prometheus.yml")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_router_configs_authenticate_and_deny_by_default():
    main = json.loads((DEPLOY / "zenoh" / "router.json").read_text())
    assert main["access_control"]["enabled"] is True
    assert main["access_control"]["default_permission"] == "deny"
    assert main["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/secrets/zenoh-users"
    subjects = {s["id"]: s["usernames"] for s in main["access_control"]["subjects"]}
    assert sorted(subjects["everyone"]) == sorted(ROLES)
    # Who may write the weights: the learner alone.
    rules = {r["id"]: r for r in main["access_control"]["rules"]}
    writers = [
        user
        for policy in main["access_control"]["policies"]
        for rule in policy["rules"]
        if "put" in rules[rule]["messages"]
        and "ingress" in rules[rule]["flows"]
        and any("weights" in k for k in rules[rule]["key_exprs"])
        for subject in policy["subjects"]
        for user in subjects[subject]
    ]
    assert writers == ["learner"]
    edge = json.loads((DEPLOY / "zenoh" / "edge-router.json").read_text())
    assert edge["transport"]["auth"]["usrpwd"]["dictionary_file"] == "/run/secrets/edge-users"
    assert edge["access_control"]["enabled"] is True
    assert edge["access_control"]["default_permission"] == "deny"
    # The edge knows its link to the main router by the main router's zid alone.
    (uplink,) = [s for s in edge["access_control"]["subjects"] if "zids" in s]
    assert uplink["zids"] == [main["id"]]


# --- Kubernetes ------------------------------------------------------------------------------


def test_k8s_manifests_parse_and_kustomization_lists_them_all():
    docs = k8s_docs()
    for doc in docs:
        assert {"apiVersion", "kind", "metadata"} <= set(doc), doc
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    listed = set(kustomization["resources"])
    assert listed == {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml"}


def test_k8s_runs_what_compose_runs():
    services = compose()["services"]
    deployments = {d["metadata"]["name"] for d in k8s_docs() if d["kind"] == "Deployment"}
    assert deployments == set(services)
    for name, service in services.items():
        (container,) = pod(name)["containers"]
        assert container["image"] == service["image"], name
        assert container["args"] == service["command"], name
        if name in SERVICES:
            env = {e["name"]: e.get("value", "") for e in container["env"]}
            want = {k: str(v) for k, v in service["environment"].items()}
            assert env == want, name
            # The signing key: a reference in both, never a value in the repository.
            (key,) = [e for e in container["env"] if e["name"] == "BOBMIMIC_SIGNING_KEY"]
            assert key["valueFrom"]["secretKeyRef"]["key"] == "signing-key", name
            assert want["BOBMIMIC_SIGNING_KEY"] == "", name


def test_k8s_ports_services_and_scrape_annotations_match_compose():
    router = pod("router")["containers"][0]
    assert [p["containerPort"] for p in router["ports"]] == [7447]
    # The Service is named `router`, the host name every --connect in compose uses.
    assert k8s("Service", "router")["spec"]["ports"][0]["port"] == 7447
    for name in SERVICES:
        template = k8s("Deployment", name)["spec"]["template"]
        (container,) = template["spec"]["containers"]
        assert [p["containerPort"] for p in container["ports"]] == [9100]
        annotations = template["metadata"]["annotations"]
        assert annotations["prometheus.io/scrape"] == "true"
        assert annotations["prometheus.io/port"] == "9100"
    assert k8s("Service", "prometheus")["spec"]["ports"][0]["port"] == 9090


def test_k8s_pods_are_non_root_and_read_only():
    for name in ("router", *SERVICES, "prometheus"):
        spec = pod(name)
        assert spec["securityContext"]["runAsNonRoot"] is True, name
        assert spec["securityContext"]["runAsUser"] != 0, name
        for container in spec["containers"]:
            context = container["securityContext"]
            assert context["readOnlyRootFilesystem"] is True, name
            assert context["allowPrivilegeEscalation"] is False, name
            assert context["capabilities"]["drop"] == ["ALL"], name


def test_k8s_learner_keeps_its_run_directory_on_a_persistent_volume():
    spec = pod("learner")
    (container,) = spec["containers"]
    mounts = {m["name"]: m["mountPath"] for m in container["volumeMounts"]}
    claims = {
        v["name"]: v["persistentVolumeClaim"]["claimName"]
        for v in spec["volumes"]
        if "persistentVolumeClaim" in v
    }
    assert mounts["runs"] == "/runs" and claims["runs"] == "learner-runs"
    assert k8s("PersistentVolumeClaim", "learner-runs")["spec"]["accessModes"] == ["ReadWriteOnce"]
    assert k8s("Deployment", "learner")["spec"]["strategy"]["type"] == "Recreate"


def test_k8s_actor_replicas_scale_one_core_each():
    deployment = k8s("Deployment", "actor")
    assert deployment["spec"]["replicas"] >= 1
    resources = deployment["spec"]["template"]["spec"]["containers"][0]["resources"]
    assert resources["requests"]["cpu"] == resources["limits"]["cpu"] == "1"


def test_k8s_credentials_match_compose_secrets():
    services = compose()["services"]
    for name in SERVICES:
        spec = pod(name)
        (container,) = spec["containers"]
        mount = next(m for m in container["volumeMounts"] if m["name"] == "password")
        assert mount["mountPath"] == "/run/secrets/zenoh-password"
        (volume,) = [v for v in spec["volumes"] if v["name"] == "password"]
        assert volume["secret"]["secretName"] == "bobmimic-zenoh"
        assert volume["secret"]["items"][0]["key"] == services[name]["secrets"][0]["source"]


def test_k8s_router_config_is_the_compose_router_config():
    data = k8s("ConfigMap", "router-config")["data"]["router.json"]
    assert json.loads(data) == json.loads((DEPLOY / "zenoh" / "router.json").read_text())
