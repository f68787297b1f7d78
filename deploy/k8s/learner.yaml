# The PPO learner: one replica (Recreate: never two learners on one run) with a persistent
# volume for its run directory, checkpoints included; it resumes from them after a restart.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: { app.kubernetes.io/name: learner }
spec:
  replicas: 1
  strategy: { type: Recreate }
  selector: { matchLabels: { app.kubernetes.io/name: learner } }
  template:
    metadata:
      labels: { app.kubernetes.io/name: learner }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      terminationGracePeriodSeconds: 60   # the learner checkpoints on SIGTERM
      containers:
        - name: learner
          image: bobmimic:latest
          args:
            - learner
            - --connect=tcp/router:7447
            - --run=compose
            - --run-dir=/runs/compose
            - --motion=walk
            - --metrics-port=9100
            - --threads=1
            - --batch=8192
            - --checkpoint-every=10
          env:
            - { name: BOBMIMIC_ASSETS, value: /assets }
            - { name: BOBMIMIC_ZENOH_USER, value: learner }
            - { name: BOBMIMIC_ZENOH_PASSWORD_FILE, value: /run/secrets/zenoh-password }
            - name: BOBMIMIC_SIGNING_KEY
              valueFrom:
                secretKeyRef: { name: bobmimic-zenoh, key: signing-key, optional: true }
            - { name: OMP_NUM_THREADS, value: "1" }
            - { name: MKL_NUM_THREADS, value: "1" }
            - { name: OPENBLAS_NUM_THREADS, value: "1" }
          ports: [{ name: metrics, containerPort: 9100 }]
          readinessProbe: { httpGet: { path: /metrics, port: 9100 }, periodSeconds: 10 }
          livenessProbe:
            httpGet: { path: /metrics, port: 9100 }
            initialDelaySeconds: 120
            periodSeconds: 10
            failureThreshold: 3
          resources: { requests: { cpu: 500m, memory: 1Gi } }
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          volumeMounts:
            - { name: assets, mountPath: /assets, readOnly: true }
            - { name: password, mountPath: /run/secrets/zenoh-password, subPath: learner-password, readOnly: true }
            - { name: tmp, mountPath: /tmp }
            - { name: runs, mountPath: /runs }
      volumes:
        - { name: assets, persistentVolumeClaim: { claimName: bobmimic-assets, readOnly: true } }
        - { name: password, secret: { secretName: bobmimic-zenoh, items: [{ key: learner-password, path: learner-password }] } }
        - { name: tmp, emptyDir: {} }
        - { name: runs, persistentVolumeClaim: { claimName: learner-runs } }
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-runs
spec:
  accessModes: [ReadWriteOnce]
  resources: { requests: { storage: 10Gi } }
