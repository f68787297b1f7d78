# Stateless actors: scale with kubectl scale deployment/actor --replicas=N. Each requests and is
# limited to one core: an actor is single-threaded, so the scheduler places one per core.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: { app.kubernetes.io/name: actor }
spec:
  replicas: 2
  selector: { matchLabels: { app.kubernetes.io/name: actor } }
  template:
    metadata:
      labels: { app.kubernetes.io/name: actor }
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001, fsGroup: 10001 }
      containers:
        - name: actor
          image: bobmimic:latest
          args:
            - actor
            - --connect=tcp/router:7447
            - --run=compose
            - --envs=32
            - --metrics-port=9100
          env:
            - { name: BOBMIMIC_ASSETS, value: /assets }
            - { name: BOBMIMIC_ZENOH_USER, value: actor }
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
          resources: { requests: { cpu: "1", memory: 1Gi }, limits: { cpu: "1", memory: 2Gi } }
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          volumeMounts:
            - { name: assets, mountPath: /assets, readOnly: true }
            - { name: password, mountPath: /run/secrets/zenoh-password, subPath: actor-password, readOnly: true }
            - { name: tmp, mountPath: /tmp }
      volumes:
        - { name: assets, persistentVolumeClaim: { claimName: bobmimic-assets, readOnly: true } }
        - { name: password, secret: { secretName: bobmimic-zenoh, items: [{ key: actor-password, path: actor-password }] } }
        - { name: tmp, emptyDir: {} }
