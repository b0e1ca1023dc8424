# One stable address in front of every ready replica (only pods whose /readyz is 200 receive requests).
apiVersion: v1
kind: Service
metadata:
  name: grip
  labels:
    app.kubernetes.io/name: grip
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: grip
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
