# One image for every bobmimic service; the command picks the service:
#   docker run bobmimic:latest actor --connect tcp/HOST:7447 --run walk --envs 8
# A first argument starting with "-" runs the Zenoh router with zenohd-style flags, so that this
# image can stand in for eclipse/zenoh in compose.yaml (see entrypoint.sh).
#
# Build it with deploy/build.sh (offline: wheels from deploy/.cache/wheels, the locally made base
# image), or from the repository root with the public Python image and the network:
#   docker build -f deploy/Dockerfile .
# Plain Dockerfile syntax: it builds with the legacy builder as well as with BuildKit.

ARG BASE_IMAGE=python:3.11-slim-bookworm

# --- stage 1: the virtualenv with every dependency (cached until pyproject.toml changes) ------
FROM ${BASE_IMAGE} AS deps
# build.sh passes --no-index (wheels only); the default reaches the CPU builds of torch, where the
# plain PyPI torch would be a multi-GB CUDA build.
ARG PIP_INSTALL_ARGS="--extra-index-url https://download.pytorch.org/whl/cpu"
ARG TORCH_VERSION=2.13.0
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1
# The wheel[s] glob lets the build go on when deploy/.cache/wheels does not exist (the default
# path); one real file (entrypoint.sh) must be named for COPY to accept an empty glob.
COPY deploy/entrypoint.sh deploy/.cache/wheel[s] /tmp/wheels/
COPY pyproject.toml /tmp/pyproject.toml
RUN python3 -c 'import tomllib; print("\n".join(tomllib.load(open("/tmp/pyproject.toml", "rb"))["project"]["dependencies"]))' > /tmp/requirements.txt \
 && python3 -m venv /opt/bobmimic \
 && /opt/bobmimic/bin/pip install -q --find-links /tmp/wheels ${PIP_INSTALL_ARGS} \
        "torch==${TORCH_VERSION}" "setuptools>=68" -r /tmp/requirements.txt \
 && find /opt/bobmimic -name __pycache__ -prune -exec rm -rf {} + \
 && rm -rf /opt/bobmimic/lib/python3*/site-packages/torch/include

# --- stage 2: the runtime image: base + the virtualenv + bobmimic itself (code last) ----------
FROM ${BASE_IMAGE}
# Marks the runtime images (not the deps stage), so build.sh can prune the superseded ones.
LABEL org.opencontainers.image.title=bobmimic
# One thread each for torch (intra-op), OpenMP and the BLAS libraries: an actor is one core's
# worth of work and more threads only fight over it. The learner raises these in compose.
# No OpenGL: the services never render, and the image carries no EGL/Mesa libraries.
ENV PATH=/opt/bobmimic/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    OMP_NUM_THREADS=1 \
    MKL_NUM_THREADS=1 \
    OPENBLAS_NUM_THREADS=1 \
    BOBMIMIC_ASSETS=/assets \
    MUJOCO_GL=disable \
    MPLCONFIGDIR=/tmp/matplotlib \
    BOBMIMIC_CACHE=/tmp/bobmimic-cache \
    HOME=/home/bob
# A fixed uid/gid (10001) so that volumes, k8s securityContext and compose `user:` agree.
RUN groupadd --gid 10001 bob \
 && useradd --uid 10001 --gid 10001 --create-home --shell /usr/sbin/nologin bob \
 && mkdir -p /runs /assets \
 && chown bob:bob /runs
COPY --from=deps /opt/bobmimic /opt/bobmimic
COPY deploy/entrypoint.sh /usr/local/bin/bobmimic-entrypoint
COPY deploy/healthcheck.py /usr/local/bin/bobmimic-healthcheck
COPY pyproject.toml README.md /src/
COPY shared /src/shared
COPY services /src/services
# No build isolation: setuptools is already in the venv, and the build must work offline.
RUN pip install -q --no-deps --no-build-isolation --no-index /src \
 && rm -rf /src \
 && chmod 0755 /usr/local/bin/bobmimic-entrypoint /usr/local/bin/bobmimic-healthcheck \
 && bobmimic --help >/dev/null
USER 10001:10001
WORKDIR /home/bob
# The router port and every service's /metrics (documentation only: compose publishes 7447).
EXPOSE 7447 9100
ENTRYPOINT ["/usr/local/bin/bobmimic-entrypoint"]
CMD ["bobmimic", "--help"]
