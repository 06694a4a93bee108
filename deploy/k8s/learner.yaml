# The learner: samples the replay, learns, publishes weights on its weight service.
# One replica (Recreate: never two learners on one run directory); it continues from the
# run directory's newest checkpoint when it restarts.
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels:
    app.kubernetes.io/name: learner
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9101"
spec:
  selector:
    app.kubernetes.io/name: learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
    - name: metrics
      port: 9101
      targetPort: metrics
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: learner
    spec:
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: fa-ddqn
          imagePullPolicy: IfNotPresent
          args:
            - learner
            - --resume-if-present
            - --metrics-listen=0.0.0.0:9101
          env:
            - name: FA_DDQN_CONFIG
              value: /etc/fa-ddqn/config.toml
          ports:
            - name: grpc
              containerPort: 50052
            - name: metrics
              containerPort: 9101
          # It trains the run's Siamese net before serving when the run has none.
          startupProbe:
            grpc:
              port: 50052
            periodSeconds: 5
            failureThreshold: 180
          readinessProbe:
            grpc:
              port: 50052
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50052
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - name: config
              mountPath: /etc/fa-ddqn
              readOnly: true
            - name: runs
              mountPath: /runs
      volumes:
        - name: config
          configMap:
            name: fa-ddqn-config
        - name: runs
          persistentVolumeClaim:
            claimName: runs
