# The prioritized replay server: one replica with a persistent volume for its checkpoints
# (written every replay.checkpoint_interval_s and at SIGTERM, restored on start).
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels:
    app.kubernetes.io/name: replay
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9100"
spec:
  selector:
    app.kubernetes.io/name: replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9100
      targetPort: metrics
---
apiVersion: v1
kind: Service
metadata:
  name: replay-headless
  labels:
    app.kubernetes.io/name: replay
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: replay
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
spec:
  serviceName: replay-headless
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: replay
  template:
    metadata:
      labels:
        app.kubernetes.io/name: replay
    spec:
      terminationGracePeriodSeconds: 60
      containers:
        - name: replay
          image: fa-ddqn
          imagePullPolicy: IfNotPresent
          args:
            - replay
            - serve
            - --listen=0.0.0.0:50051
            - --checkpoint-dir=/checkpoints
            - --resume-if-present
            - --metrics-listen=0.0.0.0:9100
          env:
            - name: FA_DDQN_CONFIG
              value: /etc/fa-ddqn/config.toml
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9100
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 4Gi
          volumeMounts:
            - name: config
              mountPath: /etc/fa-ddqn
              readOnly: true
            - name: checkpoints
              mountPath: /checkpoints
      volumes:
        - name: config
          configMap:
            name: fa-ddqn-config
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
