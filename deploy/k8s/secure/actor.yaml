# The actor with the token and TLS Secrets of this overlay (a strategic merge patch).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  template:
    spec:
      containers:
        - name: actor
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
      volumes:
        - name: token
          secret:
            secretName: fa-ddqn-token
            defaultMode: 0400
        - name: tls
          secret:
            secretName: fa-ddqn-tls
            defaultMode: 0400
