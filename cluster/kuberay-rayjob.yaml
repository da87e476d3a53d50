# A one-shot KubeRay RayJob: KubeRay starts the cluster below, submits the
# reference job to it, and deletes the cluster after the job (ttl below).
#
#   kubectl apply -f cluster/kuberay-rayjob.yaml
#   kubectl get rayjob wlplan-reference        # JOB STATUS: RUNNING, then SUCCEEDED
#   kubectl logs -f -l job-name=wlplan-reference   # the submitter streams the job's output
#   CLUSTER=$(kubectl get rayjob wlplan-reference -o jsonpath='{.status.rayClusterName}')
#   HEAD=$(kubectl get pod -l ray.io/cluster=$CLUSTER,ray.io/node-type=head -o name | cut -d/ -f2)
#   kubectl cp "$HEAD":/tmp/out ./out/reference    # before ttlSecondsAfterFinished runs out
#
# Same assumptions as kuberay-raycluster.yaml (KubeRay >= v1.5.1; an image built
# from this repository with wlplan installed and the checkout at /app). The
# entrypoint runs on the head pod; `--address auto` joins this cluster through
# the RAY_ADDRESS that Ray's job supervisor sets. See docs/cluster.md.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: wlplan-reference
  labels:
    app.kubernetes.io/name: wlplan
spec:
  entrypoint: wlplan run /app/examples/reference.toml --out /tmp/out --address auto
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600  # an hour to copy /tmp/out off the head pod
  activeDeadlineSeconds: 21600   # give up after 6 h
  rayClusterSpec:
    rayVersion: "2.61.0"  # the Ray inside the image
    authOptions:
      mode: token
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"  # no actors on the head: its cores run the driver
        dashboard-host: "0.0.0.0"  # the submitter reaches it through the head Service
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
              # For results that outlive the pod, mount a volume at /tmp/out:
              # volumeMounts: [{name: out, mountPath: /tmp/out}]
          # volumes: [{name: out, persistentVolumeClaim: {claimName: wlplan-out}}]
    workerGroupSpecs:
      - groupName: cpu
        replicas: 2
        minReplicas: 2
        maxReplicas: 2
        rayStartParams:
          num-cpus: "8"  # one one-CPU EvaluationWorker per core = the CPU limit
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
