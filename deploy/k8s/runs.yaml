# The run directory (/runs): config, Siamese weights, metrics and checkpoints. The learner
# writes it and every actor reads the Siamese weights from it, so it must be mountable by
# many pods at once (ReadWriteMany: NFS, CephFS, a cloud file store).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: runs
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 20Gi
