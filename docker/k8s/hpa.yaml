# Scale replicas on CPU: a registration keeps one core busy, so CPU utilisation of the 1-CPU request tracks
# the load. Scale-down waits 5 minutes so that short lulls do not drop warmed-up replicas.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: grip
  labels:
    app.kubernetes.io/name: grip
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: grip
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
