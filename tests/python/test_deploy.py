"""deploy/: the Kubernetes manifests validate against the Kubernetes API schemas (the
offline `kubernetes-validate`), and they, compose.yaml and the binary agree: the same
arguments per role, flags and environment variables the binary knows, ports that match the
config's addresses, mounts where the config and flags point, a config the binary accepts.

Run by scripts/test.sh; needs FA_DDQN_BIN (the built binary). Docker is not needed: the
compose cluster itself runs in tests/compose.rs.
"""

import pathlib
import subprocess
import sys
import tomllib
import unittest
from urllib.parse import urlparse

import yaml
from ci_run import fa_ddqn_binary
from kubernetes_validate import validate as k8s_validate

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
K8S = DEPLOY / "k8s"
KUBERNETES_VERSION = "1.35.0"
ROLES = ("replay", "learner", "actor")


def load_all(path):
    with open(path, encoding="utf-8") as f:
        return [doc for doc in yaml.safe_load_all(f) if doc]


def k8s_resources():
    """Every resource of deploy/k8s's kustomization (not the generated ConfigMap)."""
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    docs = []
    for resource in kustomization["resources"]:
        path = K8S / resource
        if path.is_file():
            docs.extend(load_all(path))
    return docs


def by_kind(kind, name):
    found = [d for d in k8s_resources() if d["kind"] == kind and d["metadata"]["name"] == name]
    if len(found) != 1:
        raise AssertionError(f"{kind}/{name}: {len(found)} in deploy/k8s")
    return found[0]


def workload(role):
    kind = "StatefulSet" if role == "replay" else "Deployment"
    return by_kind(kind, role)


def container(role):
    (only,) = workload(role)["spec"]["template"]["spec"]["containers"]
    return only


def compose():
    return yaml.safe_load((DEPLOY / "compose.yaml").read_text())


def flag_value(args, flag):
    for arg in args:
        if arg.startswith(f"{flag}="):
            return arg.split("=", 1)[1]
    raise AssertionError(f"{flag} not in {args}")


def port_of(address):
    return int(address.rsplit(":", 1)[1])


def strategic_merge(base, patch):
    """The parts of Kubernetes' strategic merge patch that deploy/k8s/secure uses: maps
    merge, `null` deletes a key, lists of maps merge by `name` (or `mountPath`)."""
    if isinstance(base, dict) and isinstance(patch, dict):
        merged = dict(base)
        for key, value in patch.items():
            if value is None:
                merged.pop(key, None)
            elif key in merged:
                merged[key] = strategic_merge(merged[key], value)
            else:
                merged[key] = value
        return merged
    if isinstance(base, list) and isinstance(patch, list) and all(isinstance(p, dict) for p in patch):
        key = next((k for k in ("name", "mountPath") if all(k in p for p in patch)), None)
        if key and all(isinstance(b, dict) and key in b for b in base):
            merged = list(base)
            for item in patch:
                at = [i for i, b in enumerate(merged) if b[key] == item[key]]
                if at:
                    merged[at[0]] = strategic_merge(merged[at[0]], item)
                else:
                    merged.append(item)
            return merged
    return patch


def secure_workload(role):
    """The role's workload as deploy/k8s/secure's patch leaves it."""
    kustomization = yaml.safe_load((K8S / "secure" / "kustomization.yaml").read_text())
    patched = workload(role)
    for entry in kustomization["patches"]:
        for patch in load_all(K8S / "secure" / entry["path"]):
            if patch["kind"] == patched["kind"] and patch["metadata"]["name"] == role:
                patched = strategic_merge(patched, patch)
    return patched


def secure_container(role):
    (only,) = secure_workload(role)["spec"]["template"]["spec"]["containers"]
    return only


class DeployTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.binary = fa_ddqn_binary()
        # The config as the binary reads it: unknown keys or bad values fail here.
        result = cls.run_binary("config", "--config", str(DEPLOY / "config" / "cluster.toml"))
        cls.config = tomllib.loads(result)

    @classmethod
    def run_binary(cls, *args):
        result = subprocess.run(
            [cls.binary, *args], capture_output=True, text=True, timeout=60, check=False
        )
        if result.returncode != 0:
            raise AssertionError(f"fa-ddqn {' '.join(args)} failed:\n{result.stderr}")
        return result.stdout

    def test_manifests_validate_against_the_kubernetes_schemas(self):
        files = sorted(K8S.glob("*.yaml"))
        self.assertGreaterEqual(len(files), 5)
        for path in files:
            if path.name == "kustomization.yaml":
                continue
            for doc in load_all(path):
                with self.subTest(file=path.name, kind=doc["kind"]):
                    k8s_validate(doc, KUBERNETES_VERSION, strict=True)

    def test_the_secure_overlay_mounts_its_secrets_where_its_variables_point(self):
        """deploy/k8s/secure: each patched workload validates, mounts the generated Secrets
        where FA_DDQN_TOKEN_FILE and FA_DDQN_TLS_DIR point, and probes with `fa-ddqn
        health` (Kubernetes' gRPC probes cannot speak TLS)."""
        kustomization = yaml.safe_load((K8S / "secure" / "kustomization.yaml").read_text())
        generated = {g["name"]: g["files"] for g in kustomization["secretGenerator"]}
        self.assertEqual(
            sorted(f.split("=")[0] for f in generated["fa-ddqn-tls"]),
            ["ca.pem", "cert.pem", "key.pem"],
        )
        for role in ROLES:
            with self.subTest(role=role):
                patched = secure_workload(role)
                k8s_validate(patched, KUBERNETES_VERSION, strict=True)
                spec = patched["spec"]["template"]["spec"]
                (c,) = spec["containers"]
                env = {e["name"]: e["value"] for e in c["env"]}
                secrets = {v["name"]: v["secret"]["secretName"] for v in spec["volumes"] if "secret" in v}
                self.assertEqual(set(secrets.values()), set(generated))
                mounts = {m["mountPath"]: m["name"] for m in c["volumeMounts"]}
                self.assertEqual(secrets[mounts[env["FA_DDQN_TLS_DIR"]]], "fa-ddqn-tls")
                token_dir, token_key = env["FA_DDQN_TOKEN_FILE"].rsplit("/", 1)
                self.assertEqual(secrets[mounts[token_dir]], "fa-ddqn-token")
                self.assertIn(f"{token_key}=", " ".join(generated["fa-ddqn-token"]))
                for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                    if role == "actor":
                        continue  # an HTTP probe of its metrics, which stay plaintext
                    self.assertNotIn("grpc", c[probe])
                    command = c[probe]["exec"]["command"]
                    self.assertEqual(command[:2], ["/usr/local/bin/fa-ddqn", "health"])
                    self.assertEqual(
                        port_of(command[2]), port_of(flag_value(c["args"], "--listen"))
                        if role == "replay" else port_of(self.config["distributed"]["learner_listen"])
                    )

    def test_kustomizations_name_files_that_exist(self):
        for path in sorted(DEPLOY.rglob("kustomization.yaml")):
            doc = yaml.safe_load(path.read_text())
            for resource in doc.get("resources", []):
                target = path.parent / resource
                self.assertTrue(
                    target.is_file() or (target / "kustomization.yaml").is_file(),
                    f"{path}: resource {resource} missing",
                )
            for generator in doc.get("configMapGenerator", []):
                for entry in generator["files"]:
                    source = entry.split("=", 1)[-1]
                    self.assertTrue((path.parent / source).is_file(), f"{path}: {source}")

    def test_names_the_manifests_use_resolve(self):
        """What kustomize would wire up: ConfigMaps, claims, Service selectors, the
        StatefulSet's governing Service."""
        generated = {
            g["name"]
            for g in yaml.safe_load((DEPLOY / "config" / "kustomization.yaml").read_text())[
                "configMapGenerator"
            ]
        }
        resources = k8s_resources()
        claims = {d["metadata"]["name"] for d in resources if d["kind"] == "PersistentVolumeClaim"}
        for role in ROLES:
            spec = workload(role)["spec"]
            with self.subTest(role=role):
                self.assertEqual(spec["selector"]["matchLabels"], spec["template"]["metadata"]["labels"])
                for volume in spec["template"]["spec"].get("volumes", []):
                    if "configMap" in volume:
                        self.assertIn(volume["configMap"]["name"], generated)
                    if "persistentVolumeClaim" in volume:
                        self.assertIn(volume["persistentVolumeClaim"]["claimName"], claims)
        for service in (d for d in resources if d["kind"] == "Service"):
            with self.subTest(service=service["metadata"]["name"]):
                selector = service["spec"]["selector"]
                matched = [
                    role
                    for role in ROLES
                    if selector.items() <= workload(role)["spec"]["template"]["metadata"]["labels"].items()
                ]
                self.assertEqual(len(matched), 1, selector)
                named_ports = {p["name"] for p in container(matched[0])["ports"]}
                for port in service["spec"]["ports"]:
                    self.assertIn(port["targetPort"], named_ports)
        governing = by_kind("Service", workload("replay")["spec"]["serviceName"])
        self.assertEqual(governing["spec"]["clusterIP"], "None")

    def test_compose_and_kubernetes_run_the_same_image_arguments(self):
        services = compose()["services"]
        for role in ROLES:
            with self.subTest(role=role):
                self.assertEqual(container(role)["args"], services[role]["command"])
                self.assertEqual(container(role)["image"], "fa-ddqn")
        self.assertIn("fa-ddqn:latest", services["replay"]["image"])

    def test_every_flag_and_variable_is_known_to_the_binary(self):
        services = compose()["services"]
        shm = yaml.safe_load((DEPLOY / "compose.shm.yaml").read_text())["services"]
        auth = yaml.safe_load((DEPLOY / "compose.auth.yaml").read_text())["services"]
        tls = yaml.safe_load((DEPLOY / "compose.tls.yaml").read_text())["services"]
        secure = {r: secure_container(r) for r in ROLES}
        commands = [services[r]["command"] for r in ROLES]
        commands += [services[r]["healthcheck"]["test"][2:] for r in ("replay", "learner")]
        for args in commands:
            subcommand = [a for a in args if not a.startswith("-")][:2]
            if subcommand[0] != "replay":
                subcommand = subcommand[:1]
            help_text = self.run_binary(*subcommand, "--help")
            with self.subTest(command=" ".join(subcommand)):
                for arg in args:
                    if arg.startswith("--"):
                        self.assertIn(arg.split("=", 1)[0], help_text)
                variables = {}
                role = "replay" if subcommand[0] == "replay" else subcommand[0]
                if role in services and args == services[role]["command"]:
                    variables.update(services[role].get("environment", {}))
                    variables.update(shm.get(role, {}).get("environment", {}))
                    variables.update(auth.get(role, {}).get("environment", {}))
                    variables.update(tls.get(role, {}).get("environment", {}))
                    for env in container(role).get("env", []) + secure[role].get("env", []):
                        variables[env["name"]] = env["value"]
                for name in variables:
                    if name.startswith("FA_DDQN_"):
                        self.assertIn(f"[env: {name}=", help_text, name)

    def test_ports_agree_with_the_config_and_the_flags(self):
        d = self.config["distributed"]
        listens = {
            "replay": port_of(flag_value(container("replay")["args"], "--listen")),
            "learner": port_of(d["learner_listen"]),
        }
        for role, url in (("replay", d["replay"]), ("learner", d["learner"])):
            with self.subTest(role=role):
                parsed = urlparse(url)
                self.assertEqual(parsed.hostname, role, "the config dials the Service name")
                service = by_kind("Service", role)
                ports = {p["name"]: p["port"] for p in service["spec"]["ports"]}
                self.assertEqual(ports["grpc"], parsed.port)
                self.assertEqual(listens[role], parsed.port)
                c = container(role)
                container_ports = {p["name"]: p["containerPort"] for p in c["ports"]}
                self.assertEqual(container_ports["grpc"], listens[role])
                for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
                    self.assertEqual(c[probe]["grpc"]["port"], listens[role], probe)
                health = compose()["services"][role]["healthcheck"]["test"]
                self.assertEqual(port_of(health[-1]), listens[role])
        for role in ROLES:
            with self.subTest(role=role, port="metrics"):
                metrics = port_of(flag_value(container(role)["args"], "--metrics-listen"))
                container_ports = {p["name"]: p["containerPort"] for p in container(role)["ports"]}
                self.assertEqual(container_ports["metrics"], metrics)
                published = [str(p) for p in compose()["services"][role]["ports"]]
                self.assertTrue(any(p.endswith(f":{metrics}") for p in published), published)

    def test_mounts_are_where_the_config_and_flags_point(self):
        run_dir = pathlib.PurePosixPath(self.config["train"]["run_dir"])
        for role in ROLES:
            c = container(role)
            mounts = {m["name"]: m["mountPath"] for m in c["volumeMounts"]}
            env = {e["name"]: e["value"] for e in c["env"]}
            with self.subTest(role=role):
                self.assertEqual(env["FA_DDQN_CONFIG"], f"{mounts['config']}/config.toml")
                self.assertEqual(
                    compose()["services"][role]["environment"]["FA_DDQN_CONFIG"],
                    env["FA_DDQN_CONFIG"],
                )
                if role == "replay":
                    self.assertEqual(
                        flag_value(c["args"], "--checkpoint-dir"), mounts["checkpoints"]
                    )
                else:
                    self.assertTrue(run_dir.is_relative_to(mounts["runs"]), (run_dir, mounts))


if __name__ == "__main__":
    sys.exit(unittest.main())
