# GRIP registration service (docs/deploy.md). Stateless: scale out with replicas behind the Service (the HPA
# does it on CPU). Sizes from docker/replica_usage.py on the 2-core build machine: ~0.7 CPU-s and a peak of
# ~480 MiB per replica for a 640x480 image with a 136k-point cloud, one registration at a time.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: grip
  labels:
    app.kubernetes.io/name: grip
    app.kubernetes.io/component: registration-service
spec:
  replicas: 2
  revisionHistoryLimit: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: grip
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: grip
        app.kubernetes.io/component: registration-service
    spec:
      # SIGTERM -> uvicorn stops accepting and lets in-flight registrations finish (GRIP_GRACEFUL_TIMEOUT_S);
      # the preStop sleep first gives the endpoints controller time to take the pod out of the Service.
      terminationGracePeriodSeconds: 40
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: grip
          image: grip-serve:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: GRIP_HOST
              value: "0.0.0.0"
            - name: GRIP_PORT
              value: "8000"
            # one registration at a time on one onnxruntime thread: one core per replica
            - name: GRIP_CONCURRENCY
              value: "1"
            - name: GRIP_ORT_THREADS
              value: "1"
            - name: GRIP_QUEUE_SIZE
              value: "4"
            - name: GRIP_GRACEFUL_TIMEOUT_S
              value: "30"
            # an API key from a Secret (uncomment and create it: kubectl create secret generic grip --from-literal=api-key=...)
            # - name: GRIP_API_KEY
            #   valueFrom:
            #     secretKeyRef: {name: grip, key: api-key}
          resources:
            requests:
              cpu: "1"
              memory: 768Mi
            limits:
              cpu: "2"
              memory: 1536Mi
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 10
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
