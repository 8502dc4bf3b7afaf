# k8s.yaml -- nbtfd on Kubernetes: a StatefulSet behind a Service, the
# config as a ConfigMap, the token as a Secret, the store on the pod's own
# volume. nbtfd locks its store (STORE/lock: one daemon per store; a
# second one refuses to start), so replicas never share a volume: each
# pod gets its own claim (volumeClaimTemplates, ReadWriteOnce), and a
# StatefulSet stops the old pod before its replacement mounts the volume.
# One replica here: the Service spreads requests over pods at random, and
# each pod serves only what was uploaded to it. For several replicas put
# deploy/nginx-replicas.conf in front (it routes by material name and
# sends every /v1/jobs request to one replica) and set
# http.per_ip_connections 0 (all connections then come from the proxy).
#   kubectl create secret generic nbtfd-token --from-file=token=./token
#   kubectl apply -f deploy/k8s.yaml
# The image sets no NBTFD_* variable, so this ConfigMap is what the pod runs
# with (the environment would override it).
apiVersion: v1
kind: ConfigMap
metadata:
  name: nbtfd-config
data:
  nbtfd.conf: |
    listen                     0.0.0.0:8080
    store                      /var/lib/nbtf
    auth.token_file            /etc/nbtf/secret/token
    store.mem_budget           4294967296
    http.max_connections       512
    http.connection_timeout_s  30
    http.shutdown_timeout_s    25
    eval.queue_max_queries     33554432
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: nbtfd
  labels: { app: nbtfd }
spec:
  serviceName: nbtfd
  replicas: 1
  selector:
    matchLabels: { app: nbtfd }
  template:
    metadata:
      labels: { app: nbtfd }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM drains in-flight requests (http.shutdown_timeout_s 25)
      terminationGracePeriodSeconds: 35
      securityContext:                  # the image's user nbtf (uid/gid 10001) owns the store
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: nbtfd
          image: nbtfd:latest
          args: ["--config", "/etc/nbtf/nbtfd.conf"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true    # nbtfd writes only its store
            capabilities: { drop: [ALL] }
          ports:
            - { name: http, containerPort: 8080 }
          env:
            - { name: OMP_NUM_THREADS, value: "8" }     # = the CPU limit
          resources:
            requests: { cpu: "8", memory: 8Gi }
            limits: { cpu: "8", memory: 12Gi }
          readinessProbe:               # 503 while draining: traffic moves away
            httpGet: { path: /readyz, port: http }
            periodSeconds: 5
          livenessProbe:
            httpGet: { path: /healthz, port: http }
            periodSeconds: 10
            failureThreshold: 3
          volumeMounts:
            - { name: config, mountPath: /etc/nbtf/nbtfd.conf, subPath: nbtfd.conf }
            - { name: token, mountPath: /etc/nbtf/secret, readOnly: true }
            - { name: store, mountPath: /var/lib/nbtf }
      volumes:
        - name: config
          configMap: { name: nbtfd-config }
        - name: token
          secret: { secretName: nbtfd-token }
  volumeClaimTemplates:
    - metadata:
        name: store
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 50Gi
---
apiVersion: v1
kind: Service
metadata:
  name: nbtfd
spec:
  selector: { app: nbtfd }
  ports:
    - { name: http, port: 8080, targetPort: http }
