# SGNav image: one image runs the simulator, the grounding server and the control client.
# Build (from the repository root):  docker build -f services/docker/Dockerfile -t sgnav .
# GPU build for the hf backend:       docker build -f services/docker/Dockerfile \
#                                        --build-arg TORCH_INDEX=https://download.pytorch.org/whl/cu128 -t sgnav:gpu .
# Needs BuildKit (the default builder since Docker 23; DOCKER_BUILDKIT=1 on Docker 20.10).
#
# Builds without Docker Hub or the public indexes (all optional; unset, the build is the public one):
#   --build-arg BASE_IMAGE=IMAGE            any Debian bookworm image with python3 (3.11), python3-venv and
#                                           ca-certificates, e.g. a debootstrap root file system `docker import`ed
#   --build-arg PIP_INDEX_URL=URL           pip's options, read by pip from the environment of the install steps
#   --build-arg PIP_EXTRA_INDEX_URL="URL ..."
#   --build-arg PIP_FIND_LINKS="URL ..."    e.g. a folder of local wheels served over HTTP (with --network host)
#   --build-arg PIP_TRUSTED_HOST=HOST
#   --build-arg TORCH_INDEX=                empty: torch from pip's sources above instead of the PyTorch index
#   --secret id=pip_cert,src=CA_BUNDLE      CA bundle pip trusts (e.g. a TLS-inspecting proxy's)
#   --secret id=pip_conf,src=PIP_CONF       a pip.conf instead of the PIP_* arguments: index credentials stay out of the
#                                           image's history, and a change of its URLs keeps the build cache
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}

# The project lives in a virtual environment, so the image is the same on any Python 3.11 base (the slim image's
# /usr/local Python or Debian's /usr/bin/python3, which has no pip of its own).
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    LANG=C.UTF-8 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    HF_HUB_CACHE=/models

RUN apt-get update \
    && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 \
    && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/venv \
    && printf '%s\n' '#!/bin/sh' \
        '# with-pip-secrets CMD...: CMD with the pip_cert and pip_conf build secrets, when given, in the environment' \
        '[ -s /run/secrets/pip_cert ] && export PIP_CERT=/run/secrets/pip_cert' \
        '[ -s /run/secrets/pip_conf ] && export PIP_CONFIG_FILE=/run/secrets/pip_conf' \
        'exec "$@"' > /usr/local/bin/with-pip-secrets \
    && chmod 755 /usr/local/bin/with-pip-secrets

WORKDIR /app
# Declared here, not above: a build argument's value is part of the cache key of every RUN after it.
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG PIP_INDEX_URL
ARG PIP_EXTRA_INDEX_URL
ARG PIP_FIND_LINKS
ARG PIP_TRUSTED_HOST
# torch first, from the index that matches the image flavour (the pin in pyproject.toml is the same version).
RUN --mount=type=secret,id=pip_cert --mount=type=secret,id=pip_conf \
    with-pip-secrets pip install "torch==2.13.0" ${TORCH_INDEX:+--index-url "${TORCH_INDEX}"}
# Then the dependencies alone, so that a change to the sources does not download them again.
COPY pyproject.toml README.md ./
RUN --mount=type=secret,id=pip_cert --mount=type=secret,id=pip_conf \
    python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
        > /tmp/requirements.txt \
    && with-pip-secrets pip install -r /tmp/requirements.txt \
    && rm /tmp/requirements.txt
COPY services ./services
COPY sim_service ./sim_service
COPY grounding_service ./grounding_service
COPY control_client ./control_client
COPY sgnav ./sgnav
# Top-level packages added to pyproject.toml since (training/, ...): the rest of the context, which .dockerignore
# narrows to the sources. The check fails the build when a package pattern of pyproject.toml matches no folder.
COPY . ./
RUN --mount=type=secret,id=pip_cert --mount=type=secret,id=pip_conf \
    python -c "import pathlib, tomllib; find = tomllib.load(open('pyproject.toml', 'rb'))['tool']['setuptools']['packages']['find']; missing = [p for p in find['include'] if not [d for d in pathlib.Path('.').glob(p) if (d / '__init__.py').is_file()]]; assert not missing, f'packages of pyproject.toml missing from the build context: {missing}'" \
    && with-pip-secrets pip install . \
    && sgnav --help > /dev/null

RUN useradd --create-home --uid 1000 sgnav && mkdir -p /models && chown sgnav /models
USER sgnav
# Each compose service sets its own `sgnav ...` command.
CMD ["sgnav", "--help"]
