# The DeepMimic clips and Bob's .rbs, read-only for every pod (never baked into the image).
# ReadOnlyMany needs a storage class that offers it (NFS, CephFS, a cloud file store); fill it
# once with the contents of ../shared/assets (SHA256SUMS, bob/, deepmimic/).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: bobmimic-assets
spec:
  accessModes: [ReadOnlyMany]
  resources: { requests: { storage: 1Gi } }
