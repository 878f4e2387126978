# SGNav image: one image runs the simulator, the grounding server and the control client.
# Build (from the repository root):  docker build -f services/docker/Dockerfile -t sgnav .
# GPU build for the hf backend:       docker build -f services/docker/Dockerfile \
#                                        --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 -t sgnav:gpu .
FROM python:3.11-slim-bookworm

ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    HF_HUB_CACHE=/models

RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# torch first, from the index that matches the image flavour (the pin in pyproject.toml is the same version).
RUN pip install "torch==2.13.0" --index-url "${TORCH_INDEX}"
COPY pyproject.toml README.md ./
COPY services ./services
COPY sim_service ./sim_service
COPY grounding_service ./grounding_service
COPY control_client ./control_client
COPY sgnav ./sgnav
RUN pip install .

RUN useradd --create-home --uid 1000 sgnav && mkdir -p /models && chown sgnav /models
USER sgnav
# Each compose service sets its own `sgnav ...` command.
CMD ["sgnav", "--help"]
