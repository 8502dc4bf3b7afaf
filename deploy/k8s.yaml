# k8s.yaml -- nbtfd on Kubernetes: a Deployment of replicas behind a
# Service, the config as a ConfigMap, the token as a Secret, the store on a
# shared volume (ReadWriteMany: every replica sees every upload).
#   kubectl create secret generic nbtfd-token --from-file=token=./token
#   kubectl apply -f deploy/k8s.yaml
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
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: nbtf-store
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 50Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nbtfd
  labels: { app: nbtfd }
spec:
  replicas: 3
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
      containers:
        - name: nbtfd
          image: nbtfd:latest
          args: ["--config", "/etc/nbtf/nbtfd.conf"]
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
        - name: store
          persistentVolumeClaim: { claimName: nbtf-store }
---
apiVersion: v1
kind: Service
metadata:
  name: nbtfd
spec:
  selector: { app: nbtfd }
  ports:
    - { name: http, port: 8080, targetPort: http }
