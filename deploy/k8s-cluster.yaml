# k8s-cluster.yaml -- nbtfd as a cluster on Kubernetes: three replicas that
# behave as one nbtfd behind nginx (PROTOCOL.md §4.8 "Replicas", §11 "A
# cluster's shared store"; deploy/cluster-demo.sh runs the same on one
# machine).
#
#   - one ReadWriteMany volume (nbtf-shared), mounted by every replica at
#     /shared: the shared store of materials and decoders (store.shared
#     /shared/store) and the shared jobs folder (jobs.dir /shared/jobs).
#     It must give every pod the same files with atomic rename and working
#     flock: NFSv4 (mounted "soft" so that a lost server makes file calls
#     fail instead of hang: a replica then keeps serving what it holds in
#     memory; and "actimeo=1", which bounds how long a replica can take to
#     notice a material replaced by another one), CephFS, or a CSI driver
#     with those semantics. Object-store fuse mounts do not qualify;
#   - each replica keeps its own store (its lock, scenes and temporary
#     files) on its own ReadWriteOnce claim, and its own memory and LRU;
#   - Redis carries the queue of fit jobs (a Redis Stream); run it with
#     appendonly/appendfsync always so that an accepted job survives it;
#   - nginx routes materials by name (consistent hash) and moves a dead
#     replica's names to the next one: deploy/nginx-cluster.conf, with the
#     pods' stable DNS names (re-resolved: "resolve" needs nginx 1.27.3 or
#     later).
#
#   kubectl create secret generic nbtfd-token --from-file=token=./token
#   kubectl apply -f deploy/k8s-cluster.yaml
#
# Upload materials once, through the nbtfd-router Service; jobs submitted
# there produce materials every replica serves at once.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: nbtf-shared
spec:
  accessModes: [ReadWriteMany]
  storageClassName: nfs-client          # any class whose volumes are RWX with rename and flock
  resources:
    requests:
      storage: 200Gi
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: nbtfd-cluster-config
data:
  nbtfd.conf: |
    listen                     0.0.0.0:8080
    store                      /var/lib/nbtf
    store.shared               /shared/store
    auth.token_file            /etc/nbtf/secret/token
    store.mem_budget           4294967296
    http.max_connections       512
    http.per_ip_connections    0
    http.connection_timeout_s  30
    http.shutdown_timeout_s    25
    eval.queue_max_queries     33554432
    jobs.queue                 redis
    jobs.redis                 nbtf-redis:6379
    jobs.dir                   /shared/jobs
    jobs.claim_idle_ms         30000
---
# Redis for the job queue (one instance; its data on its own volume)
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: nbtf-redis
  labels: { app: nbtf-redis }
spec:
  serviceName: nbtf-redis
  replicas: 1
  selector:
    matchLabels: { app: nbtf-redis }
  template:
    metadata:
      labels: { app: nbtf-redis }
    spec:
      containers:
        - name: redis
          image: redis:7.2
          args: ["--appendonly", "yes", "--appendfsync", "always", "--dir", "/data"]
          ports:
            - { name: redis, containerPort: 6379 }
          volumeMounts:
            - { name: data, mountPath: /data }
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 1Gi
---
apiVersion: v1
kind: Service
metadata:
  name: nbtf-redis
spec:
  selector: { app: nbtf-redis }
  ports:
    - { name: redis, port: 6379, targetPort: redis }
---
# the replicas: stable names nbtfd-0.nbtfd, nbtfd-1.nbtfd, nbtfd-2.nbtfd
# (the headless Service below); jobs.replica defaults to HOSTNAME-PID,
# which is the pod's name and stays unique
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: nbtfd
  labels: { app: nbtfd }
spec:
  serviceName: nbtfd
  replicas: 3
  podManagementPolicy: Parallel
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
      terminationGracePeriodSeconds: 35
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001                  # NFS may ignore it: export the share owned by 10001
      containers:
        - name: nbtfd
          image: nbtfd:latest
          args: ["--config", "/etc/nbtf/nbtfd.conf"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities: { drop: [ALL] }
          ports:
            - { name: http, containerPort: 8080 }
          env:
            - { name: OMP_NUM_THREADS, value: "8" }
          resources:
            requests: { cpu: "8", memory: 8Gi }
            limits: { cpu: "8", memory: 12Gi }
          readinessProbe:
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
            - { name: shared, mountPath: /shared }
      volumes:
        - name: config
          configMap: { name: nbtfd-cluster-config }
        - name: token
          secret: { secretName: nbtfd-token }
        - name: shared
          persistentVolumeClaim: { claimName: nbtf-shared }
  volumeClaimTemplates:
    - metadata:
        name: store
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
---
apiVersion: v1
kind: Service
metadata:
  name: nbtfd
spec:
  clusterIP: None                       # headless: the pods' own DNS names, for nginx
  selector: { app: nbtfd }
  ports:
    - { name: http, port: 8080, targetPort: http }
---
# nginx: deploy/nginx-cluster.conf with the replicas' DNS names
apiVersion: v1
kind: ConfigMap
metadata:
  name: nbtfd-router
data:
  nginx.conf: |
    worker_processes auto;
    events { worker_connections 4096; }
    http {
      access_log off;
      resolver kube-dns.kube-system.svc.cluster.local valid=5s;
      upstream nbtfd_replicas {
        zone nbtfd_replicas 64k;
        hash $nbtf_route consistent;
        server nbtfd-0.nbtfd.default.svc.cluster.local:8080 resolve max_fails=1 fail_timeout=10s;
        server nbtfd-1.nbtfd.default.svc.cluster.local:8080 resolve max_fails=1 fail_timeout=10s;
        server nbtfd-2.nbtfd.default.svc.cluster.local:8080 resolve max_fails=1 fail_timeout=10s;
        keepalive 64;
      }
      map $uri $nbtf_route {
        ~^/v1/materials/(?<m>[A-Za-z0-9._-]+)   $m;
        ~^/v2/models/(?<m>[A-Za-z0-9._-]+)      $m;
        ~^/v1/jobs(/|:|$)                       $request_id;
        default                                 $uri;
      }
      server {
        listen 8080;
        client_max_body_size 256m;
        client_body_timeout 60s;
        proxy_http_version 1.1;
        proxy_set_header Connection "";
        proxy_set_header X-Request-Id $request_id;
        proxy_set_header Host $host;
        proxy_read_timeout 300s;
        proxy_connect_timeout 2s;
        proxy_next_upstream error timeout http_502 http_503 http_504 non_idempotent;
        proxy_next_upstream_tries 3;
        location / {
          client_body_buffer_size 16m;
          proxy_pass http://nbtfd_replicas;
        }
        location /v1/jobs {
          client_max_body_size 64g;
          client_body_timeout 300s;
          proxy_request_buffering on;
          proxy_pass http://nbtfd_replicas;
        }
        location = /nginx-health { return 200 "ok\n"; }
      }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: nbtfd-router
  labels: { app: nbtfd-router }
spec:
  replicas: 1                           # one router: its hash ring and down marks are its own
  selector:
    matchLabels: { app: nbtfd-router }
  template:
    metadata:
      labels: { app: nbtfd-router }
    spec:
      containers:
        - name: nginx
          image: nginx:1.28
          ports:
            - { name: http, containerPort: 8080 }
          readinessProbe:
            httpGet: { path: /nginx-health, port: http }
            periodSeconds: 5
          volumeMounts:
            - { name: conf, mountPath: /etc/nginx/nginx.conf, subPath: nginx.conf }
      volumes:
        - name: conf
          configMap: { name: nbtfd-router }
---
apiVersion: v1
kind: Service
metadata:
  name: nbtfd-router
spec:
  selector: { app: nbtfd-router }
  ports:
    - { name: http, port: 8080, targetPort: http }
