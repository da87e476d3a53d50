# A long-lived KubeRay RayCluster for wlplan: one head, one group of two workers.
#
#   kubectl apply -f cluster/kuberay-raycluster.yaml
#   kubectl port-forward service/wlplan-head-svc 8265:8265 &
#   export RAY_AUTH_MODE=token
#   export RAY_AUTH_TOKEN=$(kubectl get secret wlplan --template={{.data.auth_token}} | base64 -d)
#   ray job submit --address http://127.0.0.1:8265 -- \
#       wlplan run /app/examples/reference.toml --out /tmp/out --address auto
#   kubectl delete -f cluster/kuberay-raycluster.yaml
#
# Assumes KubeRay operator v1.5.1 or newer (authOptions) and an image built from
# this repository: Ray 2.61.0 on Python 3.11 with wlplan installed and the
# checkout at /app (cluster/Dockerfile). Replace IMAGE below.
# See docs/cluster.md.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: wlplan
  labels:
    app.kubernetes.io/name: wlplan
spec:
  rayVersion: "2.61.0"  # the Ray inside the image; the operator relies on it
  # KubeRay makes a Secret "wlplan" with a random token and gives it to every pod.
  authOptions:
    mode: token
  headGroupSpec:
    rayStartParams:
      # No CPUs offered: no EvaluationWorker lands on the head, whose cores stay
      # with the `wlplan run` driver (coordinator, cache) and Ray's services.
      num-cpus: "0"
      dashboard-host: "0.0.0.0"  # reached through the head Service; token-protected
      disable-usage-stats: "true"
    template:
      spec:
        containers:
          - name: ray-head
            image: registry.example.com/wlplan:0.1.0  # IMAGE
            env:
              - name: RAY_USAGE_STATS_ENABLED
                value: "0"
            ports:
              - containerPort: 6379
                name: gcs-server
              - containerPort: 8265
                name: dashboard
              - containerPort: 10001
                name: client
            resources:
              requests: {cpu: "2", memory: 8Gi}
              limits: {cpu: "2", memory: 8Gi}
  workerGroupSpecs:
    - groupName: cpu
      replicas: 2
      minReplicas: 2
      maxReplicas: 2
      rayStartParams:
        # One one-CPU EvaluationWorker per core; equal to the container's CPU limit.
        num-cpus: "8"
      template:
        spec:
          containers:
            - name: ray-worker
              image: registry.example.com/wlplan:0.1.0  # IMAGE
              env:
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
              lifecycle:
                preStop:
                  exec:
                    command: ["/bin/sh", "-c", "ray stop"]
              resources:
                requests: {cpu: "8", memory: 16Gi}
                limits: {cpu: "8", memory: 16Gi}
