# BlueOS extension example: rovshield as a BlueOS extension on the companion computer.
# Build on (or for) aarch64:
#   docker buildx build --platform linux/arm64 -f deploy/blueos/Dockerfile -t you/rovshield:0.1.0 .
# Install through BlueOS -> Extensions -> Installed -> "+" (custom extension) with this image,
# or publish the metadata to the BlueOS extensions repository.
#
# The container uses the host network so that the driver reaches ArduSub through BlueOS's
# MAVLink router (configs/driver.toml: connection = "tcp:127.0.0.1:5777") and the bus stays on
# 127.0.0.1. Flight logs go to /usr/blueos/extensions/rovshield on the host.
FROM python:3.11-slim-bookworm

WORKDIR /opt/rovshield
COPY pyproject.toml README.md ./
COPY bus bus
COPY shield shield
COPY perception perception
COPY policy policy
COPY drivers drivers
COPY sim_stub sim_stub
COPY configs configs
# The CPU wheel of torch first (aarch64 wheels exist for every dependency), then the rest.
# Then the shield's numba kernels are compiled once into their cache (else the first start
# pays ~2 s), from / so that it is the installed copy that is compiled, not ./shield.
RUN pip install --no-cache-dir "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu \
 && pip install --no-cache-dir . \
 && cd / && python -m shield.runtime.level_kernels

# Demo credentials ship in configs/bus.toml: mount your own bus.toml over it on a real vehicle.
ENV PYTHONUNBUFFERED=1
STOPSIGNAL SIGTERM
CMD ["rovshield", "up", "--launch", "/opt/rovshield/configs/launch.toml"]

LABEL version="0.1.0"
LABEL type="device-integration"
LABEL tags='["safety", "docking", "autonomy"]'
LABEL readme="https://example.invalid/rovshield/README.md"
LABEL authors='[{"name": "rovshield developers", "email": "rovshield@example.invalid"}]'
LABEL company='{"about": "Reachability-verified safety shield for BlueROV2 docking", "name": "rovshield", "email": "rovshield@example.invalid"}'
LABEL requirements="core >= 1.1"
LABEL permissions='{\
  "NetworkMode": "host",\
  "HostConfig": {\
    "NetworkMode": "host",\
    "Binds": ["/usr/blueos/extensions/rovshield:/opt/rovshield/logs"],\
    "RestartPolicy": {"Name": "no"}\
  }\
}'
