# The stack's image: slim Python 3.11, the project and its pinned dependencies in a venv, a
# non-root user. Two stages: the build stage's pip, binutils, caches and build files stay out of
# the image, which holds the base and /opt/venv only.
FROM python:3.11-slim AS build
# binutils: `strip` for the packages' compiled extensions, most shipped with their symbols.
RUN apt-get update -q && apt-get install -y -q --no-install-recommends binutils \
    && rm -rf /var/lib/apt/lists/*
RUN python -m venv /opt/venv
# The pinned dependencies first (deploy/requirements.txt): their layer is reused until the pins change.
COPY deploy/requirements.txt /tmp/requirements.txt
RUN /opt/venv/bin/pip install --no-cache-dir --no-compile -r /tmp/requirements.txt
WORKDIR /src
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY armctl ./armctl
COPY hybrid_arm ./hybrid_arm
COPY deploy/image-slim.sh /tmp/image-slim.sh
# The project without its dependencies (they are the pins above: matplotlib is left out), then
# /tmp/image-slim.sh: no tests, pip or setuptools; extensions stripped; bytecode for what runs.
RUN /opt/venv/bin/pip install --no-cache-dir --no-compile --no-deps . \
    && cd / && sh /tmp/image-slim.sh /opt/venv
# Both stages' images carry it, so that old ones can be pruned by it alone (tests/compose).
LABEL org.hybrid-arm.image=1

FROM python:3.11-slim
COPY --from=build /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH PYTHONUNBUFFERED=1
# /logs exists and belongs to the service user: a named volume mounted there is created from it,
# so the recorder (uid 1000) can write its files (an absent /logs gave a root-owned volume).
RUN useradd --create-home --uid 1000 arm && install -d -o arm -g arm /logs
WORKDIR /opt/hybrid-arm
# The shipped Zenoh configurations (authentication, access rules, TLS): mounted copies override them.
COPY deploy ./deploy
USER arm
EXPOSE 7447
CMD ["armctl", "up", "--sim", "--listen", "tcp/0.0.0.0:7447"]
LABEL org.hybrid-arm.image=1
