#!/usr/bin/python3
"""Reads the Kubernetes manifests (as the JSON list `kubectl ... -o json` prints) for docker/test.sh.

  k8s_facts.py check SERVER.json SWEEP.json GATHER.json IMAGE_USER
      checks the facts that matter: probes on /readyz and /healthz at the container's port,
      non-root security contexts with the image's user, read-only root filesystems, resources,
      a grace period that covers the shutdown timeout, the Service and the HPA aimed at the
      Deployment, an Indexed Job whose SHARDS equals its completions and whose arguments are
      biped-sim's sweep flags. Prints one line per fact; exits 1 on the first that fails.
  k8s_facts.py probes SERVER.json
      "PATH PORT" for each probe of the Deployment's container.
  k8s_facts.py completions SWEEP.json
  k8s_facts.py configmap SWEEP.json DIR
      writes the sweep Job's ConfigMap files into DIR.
  k8s_facts.py pod-run MANIFEST.json JOB_NAME INDEX CONFIGMAP_DIR VOLUME_DIR IMAGE
      NUL-separated arguments for `podman run` that run the Job's pod for completion INDEX the
      way the kubelet would: its user, read-only root, dropped capabilities, env, mounts, and
      command with $(VAR) references expanded.
"""

import json
import re
import sys


def fail(msg):
    print(f"k8s_facts: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def ok(msg):
    print(f"  ok: {msg}")


def load(path):
    # kubectl prints one JSON object after another (or a List)
    with open(path, encoding="utf-8") as f:
        text = f.read()
    decoder = json.JSONDecoder()
    items, pos = [], 0
    while True:
        while pos < len(text) and text[pos].isspace():
            pos += 1
        if pos == len(text):
            break
        doc, pos = decoder.raw_decode(text, pos)
        items += doc["items"] if doc.get("kind") == "List" else [doc]
    return items


def one(items, kind, name=None):
    found = [o for o in items if o["kind"] == kind and (name is None or o["metadata"]["name"] == name)]
    if len(found) != 1:
        fail(f"expected one {kind}{' ' + name if name else ''}, found {len(found)}")
    return found[0]


def container_port(container, port):
    if isinstance(port, int):
        return port
    for p in container.get("ports", []):
        if p.get("name") == port:
            return p["containerPort"]
    fail(f"container {container['name']} has no port named {port}")
    return None


def env_values(container):
    return {e["name"]: e.get("value") for e in container.get("env", [])}


def expand(text, env):
    # the kubelet's $(VAR) expansion; $$ escapes, unknown references stay as they are
    def sub(m):
        if m.group(0) == "$$":
            return "$"
        return env.get(m.group(1), m.group(0))
    return re.sub(r"\$\$|\$\(([A-Za-z_][A-Za-z0-9_]*)\)", sub, text)


def check_pod_security(what, pod, container, uid, gid):
    psc = pod.get("securityContext", {})
    csc = container.get("securityContext", {})
    if psc.get("runAsNonRoot") is not True:
        fail(f"{what}: runAsNonRoot is not true")
    if psc.get("runAsUser") != uid or psc.get("runAsGroup") != gid:
        fail(f"{what}: runs as {psc.get('runAsUser')}:{psc.get('runAsGroup')}, the image's user is {uid}:{gid}")
    if csc.get("readOnlyRootFilesystem") is not True:
        fail(f"{what}: the root filesystem is not read-only")
    if csc.get("allowPrivilegeEscalation") is not False:
        fail(f"{what}: privilege escalation is allowed")
    if csc.get("capabilities", {}).get("drop") != ["ALL"]:
        fail(f"{what}: capabilities are not all dropped")
    res = container.get("resources", {})
    for part in ("requests", "limits"):
        for r in ("cpu", "memory"):
            if r not in res.get(part, {}):
                fail(f"{what}: no {part}.{r}")
    ok(f"{what}: non-root {uid}:{gid} (the image's user), read-only root, no capabilities, "
       f"requests {res['requests']} limits {res['limits']}")


def check(server_path, sweep_path, gather_path, image_user):
    uid, gid = (int(x) for x in image_user.split(":"))
    if uid == 0:
        fail("the image runs as root")
    server = load(server_path)
    dep = one(server, "Deployment")
    pod = dep["spec"]["template"]["spec"]
    labels = dep["spec"]["template"]["metadata"]["labels"]
    if len(pod["containers"]) != 1:
        fail("the Deployment should have one container")
    c = pod["containers"][0]
    env = env_values(c)
    port = int(env.get("BIPED_PORT", "8080"))
    if env.get("BIPED_BIND") != "0.0.0.0":
        fail("the Deployment does not bind 0.0.0.0")
    for probe, path in (("readinessProbe", "/readyz"), ("livenessProbe", "/healthz"),
                        ("startupProbe", "/healthz")):
        get = c.get(probe, {}).get("httpGet")
        if not get:
            fail(f"no HTTP {probe}")
        if get["path"] != path:
            fail(f"{probe} asks {get['path']}, expected {path}")
        if container_port(c, get["port"]) != port:
            fail(f"{probe} asks port {get['port']}, the server listens on {port}")
    ok(f"probes: readiness /readyz, liveness and startup /healthz, on the server's port {port}")
    check_pod_security("Deployment", pod, c, uid, gid)
    pre_stop = c.get("lifecycle", {}).get("preStop", {}).get("exec", {}).get("command", [])
    pause = float(pre_stop[1]) if pre_stop[:1] == ["sleep"] else 0.0
    shutdown = float(env.get("BIPED_SHUTDOWN_TIMEOUT", "5"))
    grace = pod.get("terminationGracePeriodSeconds", 30)
    if grace <= pause + shutdown:
        fail(f"grace period {grace} s does not cover preStop {pause} s + shutdown timeout {shutdown} s")
    ok(f"grace period {grace} s > preStop {pause:g} s + BIPED_SHUTDOWN_TIMEOUT {shutdown:g} s")

    svc = one(server, "Service")
    if any(labels.get(k) != v for k, v in svc["spec"]["selector"].items()):
        fail("the Service's selector does not match the Deployment's pods")
    for p in svc["spec"]["ports"]:
        if container_port(c, p["targetPort"]) != port:
            fail(f"the Service targets {p['targetPort']}, not the server's port")
    ok(f"Service: selects the pods, port {svc['spec']['ports'][0]['port']} -> {port}, "
       f"affinity {svc['spec'].get('sessionAffinity', 'None')}")
    hpa = one(server, "HorizontalPodAutoscaler")
    ref = hpa["spec"]["scaleTargetRef"]
    if ref["kind"] != "Deployment" or ref["name"] != dep["metadata"]["name"]:
        fail("the HPA does not scale the Deployment")
    if not any(m.get("resource", {}).get("name") == "cpu" for m in hpa["spec"]["metrics"]):
        fail("the HPA has no CPU metric")
    ok(f"HPA: scales the Deployment on CPU, {hpa['spec']['minReplicas']}..{hpa['spec']['maxReplicas']} replicas")

    sweep = load(sweep_path)
    job = one(sweep, "Job")
    spec = job["spec"]
    if spec.get("completionMode") != "Indexed":
        fail("the sweep Job is not Indexed")
    n = spec["completions"]
    jpod = spec["template"]["spec"]
    jc = jpod["containers"][0]
    jenv = env_values(jc)
    if jenv.get("SHARDS") != str(n):
        fail(f"the sweep Job's SHARDS is {jenv.get('SHARDS')}, its completions {n}")
    argv = jc.get("command", []) + jc.get("args", [])
    if argv[:2] != ["biped-sim", "sweep"] or "--shard" not in argv:
        fail(f"the sweep Job does not run biped-sim sweep --shard: {argv}")
    shard = argv[argv.index("--shard") + 1]
    if shard != "$(JOB_COMPLETION_INDEX)/$(SHARDS)":
        fail(f"the sweep Job's shard is {shard}")
    ok(f"sweep Job: Indexed, {n} completions = SHARDS, runs: {' '.join(argv)}")
    check_pod_security("sweep Job", jpod, jc, uid, gid)
    gather = one(load(gather_path), "Job")
    gc = gather["spec"]["template"]["spec"]["containers"][0]
    if env_values(gc).get("SHARDS") != str(n):
        fail(f"the gather Job's SHARDS is {env_values(gc).get('SHARDS')}, the sweep's completions {n}")
    claims = {v["persistentVolumeClaim"]["claimName"] for v in
              jpod["volumes"] + gather["spec"]["template"]["spec"]["volumes"] if "persistentVolumeClaim" in v}
    if len(claims) != 1 or not any(o["kind"] == "PersistentVolumeClaim" and o["metadata"]["name"] in claims
                                   for o in sweep):
        fail(f"the sweep and gather Jobs do not share the one results claim: {claims}")
    ok(f"gather Job: SHARDS = {n}, shares the claim {claims.pop()} with the shards")
    check_pod_security("gather Job", gather["spec"]["template"]["spec"], gc, uid, gid)


def pod_run(manifest_path, job_name, index, configmap_dir, volume_dir, image):
    items = load(manifest_path)
    job = one(items, "Job", job_name)
    pod = job["spec"]["template"]["spec"]
    c = pod["containers"][0]
    env = {k: v for k, v in env_values(c).items() if v is not None}
    if job["spec"].get("completionMode") == "Indexed":
        env["JOB_COMPLETION_INDEX"] = str(index)
    psc = pod.get("securityContext", {})
    args = ["--rm", "--network=none", "--read-only", "--tmpfs", "/tmp",
            f"--user={psc['runAsUser']}:{psc['runAsGroup']}", "--cap-drop=ALL",
            "--security-opt=no-new-privileges", "--no-healthcheck"]
    for k, v in env.items():
        args += ["--env", f"{k}={v}"]
    volumes = {v["name"]: v for v in pod.get("volumes", [])}
    for m in c.get("volumeMounts", []):
        v = volumes[m["name"]]
        if "configMap" in v:
            args += ["--volume", f"{configmap_dir}:{m['mountPath']}:ro"]
        elif "persistentVolumeClaim" in v:
            args += ["--volume", f"{volume_dir}:{m['mountPath']}" + (":ro" if m.get("readOnly") else "")]
        else:
            fail(f"volume {m['name']}: only configMap and persistentVolumeClaim are emulated")
    args.append(image)
    args += [expand(a, env) for a in c.get("command", []) + c.get("args", [])]
    sys.stdout.write("\0".join(args) + "\0")


def main(argv):
    if len(argv) < 2:
        fail(__doc__)
    cmd = argv[1]
    if cmd == "check" and len(argv) == 6:
        check(*argv[2:])
    elif cmd == "probes" and len(argv) == 3:
        c = one(load(argv[2]), "Deployment")["spec"]["template"]["spec"]["containers"][0]
        for probe in ("readinessProbe", "livenessProbe", "startupProbe"):
            get = c[probe]["httpGet"]
            print(get["path"], container_port(c, get["port"]))
    elif cmd == "completions" and len(argv) == 3:
        print(one(load(argv[2]), "Job")["spec"]["completions"])
    elif cmd == "configmap" and len(argv) == 4:
        for name, text in one(load(argv[2]), "ConfigMap")["data"].items():
            with open(f"{argv[3]}/{name}", "w", encoding="utf-8") as f:
                f.write(text)
    elif cmd == "pod-run" and len(argv) == 8:
        pod_run(argv[2], argv[3], int(argv[4]), argv[5], argv[6], argv[7])
    else:
        fail(__doc__)


if __name__ == "__main__":
    main(sys.argv)
