# Actors: stateless, as many as you like (`kubectl scale deployment/actor --replicas=N`).
# `--id=auto` derives each one's id (seed, name, metrics label) from its pod name.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: actor
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9102"
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: actor
          image: fa-ddqn
          imagePullPolicy: IfNotPresent
          args:
            - actor
            - --id=auto
            - --metrics-listen=0.0.0.0:9102
          env:
            - name: FA_DDQN_CONFIG
              value: /etc/fa-ddqn/config.toml
          ports:
            - name: metrics
              containerPort: 9102
          # Actors serve no gRPC: their metrics endpoint answers while they run.
          livenessProbe:
            httpGet:
              path: /metrics
              port: metrics
            initialDelaySeconds: 30
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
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
