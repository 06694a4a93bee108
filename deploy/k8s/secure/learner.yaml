# The learner with the token and TLS Secrets of this overlay (a strategic merge patch).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  template:
    spec:
      containers:
        - name: learner
          env:
            - name: FA_DDQN_TOKEN_FILE
              value: /run/secrets/fa-ddqn/token/token
            - name: FA_DDQN_TLS_DIR
              value: /run/secrets/fa-ddqn/tls
          volumeMounts:
            - name: token
              mountPath: /run/secrets/fa-ddqn/token
              readOnly: true
            - name: tls
              mountPath: /run/secrets/fa-ddqn/tls
              readOnly: true
          startupProbe:
            grpc: null
            exec:
              command: [/usr/local/bin/fa-ddqn, health, "127.0.0.1:50052"]
          readinessProbe:
            grpc: null
            exec:
              command: [/usr/local/bin/fa-ddqn, health, "127.0.0.1:50052"]
          livenessProbe:
            grpc: null
            exec:
              command: [/usr/local/bin/fa-ddqn, health, "127.0.0.1:50052"]
      volumes:
        - name: token
          secret:
            secretName: fa-ddqn-token
            defaultMode: 0400
        - name: tls
          secret:
            secretName: fa-ddqn-tls
            defaultMode: 0400
