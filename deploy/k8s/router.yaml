# The Zenoh router: the eclipse/zenoh image (as compose's default) with the same config file,
# user dictionary and command. Actors on other machines or clusters reach it through the
# Service; make it a LoadBalancer or NodePort for that (the router authenticates every session).
apiVersion: v1
kind: ConfigMap
metadata:
  name: router-config
data:
  # A copy of deploy/zenoh/router.json (tests/test_deploy_manifests.py checks they agree).
  router.json: |
    {
      "id": "b0b0b0b0b0b0b0b0",
      "mode": "router",
      "scouting": { "multicast": { "enabled": false } },
      "transport": { "auth": { "usrpwd": { "dictionary_file": "/run/secrets/zenoh-users" } } },
      "access_control": {
        "enabled": true,
        "default_permission": "deny",
        "rules": [
          {
            "id": "read",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": ["bobmimic/**"]
          },
          {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["put", "delete", "reply", "declare_queryable", "liveliness_token"],
            "key_exprs": ["bobmimic/**"]
          },
          {
            "id": "learner-writes",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put", "delete", "declare_queryable", "reply"],
            "key_exprs": ["bobmimic/*/weights", "bobmimic/*/config", "bobmimic/*/status/learner/**"]
          },
          {
            "id": "learner-token",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["liveliness_token"],
            "key_exprs": ["bobmimic/*/alive/learner/**"]
          },
          {
            "id": "curriculum-writes",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put", "delete", "declare_queryable", "reply"],
            "key_exprs": ["bobmimic/*/curriculum", "bobmimic/*/status/curriculum/**"]
          },
          {
            "id": "curriculum-token",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["liveliness_token"],
            "key_exprs": ["bobmimic/*/alive/curriculum/**"]
          },
          {
            "id": "evaluator-writes",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put", "delete", "declare_queryable", "reply"],
            "key_exprs": ["bobmimic/*/metrics/**", "bobmimic/*/status/evaluator/**"]
          },
          {
            "id": "evaluator-token",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["liveliness_token"],
            "key_exprs": ["bobmimic/*/alive/evaluator/**"]
          },
          {
            "id": "actor-writes",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put", "delete", "declare_queryable", "reply"],
            "key_exprs": ["bobmimic/*/traj/**", "bobmimic/*/episodes/**", "bobmimic/*/status/actor/**"]
          },
          {
            "id": "actor-token",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["liveliness_token"],
            "key_exprs": ["bobmimic/*/alive/actor/**"]
          }
        ],
        "subjects": [
          { "id": "everyone", "usernames": ["learner", "curriculum", "evaluator", "actor", "operator", "edge"] },
          { "id": "learner", "usernames": ["learner"] },
          { "id": "curriculum", "usernames": ["curriculum"] },
          { "id": "evaluator", "usernames": ["evaluator"] },
          { "id": "actors", "usernames": ["actor", "edge"] }
        ],
        "policies": [
          { "subjects": ["everyone"], "rules": ["read", "deliver"] },
          { "subjects": ["learner"], "rules": ["learner-writes", "learner-token"] },
          { "subjects": ["curriculum"], "rules": ["curriculum-writes", "curriculum-token"] },
          { "subjects": ["evaluator"], "rules": ["evaluator-writes", "evaluator-token"] },
          { "subjects": ["actors"], "rules": ["actor-writes", "actor-token"] }
        ]
      }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  labels: { app.kubernetes.io/name: router }
spec:
  replicas: 1
  selector: { matchLabels: { app.kubernetes.io/name: router } }
  template:
    metadata:
      labels: { app.kubernetes.io/name: router }
    spec:
      securityContext: { runAsNonRoot: true, runAsUser: 10001, runAsGroup: 10001 }
      containers:
        - name: router
          image: eclipse/zenoh:1.10.2
          args: ["--config", "/etc/zenoh/router.json", "--listen", "tcp/0.0.0.0:7447"]
          ports: [{ name: zenoh, containerPort: 7447 }]
          readinessProbe: { tcpSocket: { port: 7447 }, periodSeconds: 5 }
          livenessProbe: { tcpSocket: { port: 7447 }, periodSeconds: 10, failureThreshold: 3 }
          resources: { requests: { cpu: 250m, memory: 128Mi } }
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          volumeMounts:
            - { name: config, mountPath: /etc/zenoh, readOnly: true }
            - { name: users, mountPath: /run/secrets/zenoh-users, subPath: zenoh-users, readOnly: true }
      volumes:
        - { name: config, configMap: { name: router-config } }
        - { name: users, secret: { secretName: bobmimic-zenoh, items: [{ key: zenoh-users, path: zenoh-users }] } }
---
apiVersion: v1
kind: Service
metadata:
  name: router   # the name every service connects to: tcp/router:7447, as in compose
spec:
  selector: { app.kubernetes.io/name: router }
  ports: [{ name: zenoh, port: 7447, targetPort: 7447 }]
