# vega on Kubernetes: the coordinator as a StatefulSet (one replica, its redb state and shard store on a
# PersistentVolume, exposed as the Zenoh router through a Service) and workers as a Deployment (scale it).
#
#   kubectl apply -f deploy/k8s/vega.yaml
#   kubectl -n vega scale deployment/vega-worker --replicas=50
#   kubectl -n vega port-forward svc/vega-coordinator 7447:7447 &
#   vega submit job.toml --connect tcp/127.0.0.1:7447
#   vega status --watch --connect tcp/127.0.0.1:7447
#   vega pull 1 --to ./out --connect tcp/127.0.0.1:7447
apiVersion: v1
kind: Namespace
metadata:
  name: vega
---
apiVersion: v1
kind: Service
metadata:
  name: vega-coordinator
  namespace: vega
spec:
  selector: { app: vega-coordinator }
  ports:
    - name: zenoh
      port: 7447
      targetPort: 7447
      protocol: TCP
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: vega-coordinator
  namespace: vega
spec:
  serviceName: vega-coordinator
  replicas: 1            # exactly one coordinator per cluster name
  selector:
    matchLabels: { app: vega-coordinator }
  template:
    metadata:
      labels: { app: vega-coordinator }
    spec:
      terminationGracePeriodSeconds: 20
      containers:
        - name: coordinator
          image: ghcr.io/example/vega:latest
          args: ["coordinator", "--listen", "tcp/0.0.0.0:7447", "--state", "/var/lib/vega"]
          env:
            - { name: VEGA_LEASE_MS, value: "30000" }
            - { name: VEGA_MAX_ATTEMPTS, value: "3" }
          ports:
            - { containerPort: 7447, name: zenoh }
          volumeMounts:
            - { name: state, mountPath: /var/lib/vega }
          resources:
            requests: { cpu: "1", memory: 512Mi }
            limits: { memory: 2Gi }
          readinessProbe:
            tcpSocket: { port: 7447 }
            periodSeconds: 5
  volumeClaimTemplates:
    - metadata:
        name: state
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: { storage: 200Gi }   # the shard store: size for the job's output
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: vega-worker
  namespace: vega
spec:
  replicas: 4
  selector:
    matchLabels: { app: vega-worker }
  template:
    metadata:
      labels: { app: vega-worker }
    spec:
      # SIGTERM on scale-down: the worker cancels its shard and leaves; the shard is requeued at once.
      terminationGracePeriodSeconds: 30
      containers:
        - name: worker
          image: ghcr.io/example/vega:latest
          args: ["worker", "--connect", "tcp/vega-coordinator.vega.svc.cluster.local:7447", "--work-dir", "/scratch"]
          env:
            - name: VEGA_WORKER_POD
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
          volumeMounts:
            - { name: scratch, mountPath: /scratch }
          resources:
            requests: { cpu: "8", memory: 4Gi }
            limits: { memory: 8Gi }
      volumes:
        - name: scratch
          emptyDir: {}
