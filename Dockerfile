# The stack's image: slim Python 3.11, the project installed, a non-root user.
FROM python:3.11-slim
WORKDIR /opt/hybrid-arm
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY armctl ./armctl
# The shipped Zenoh configurations (authentication, access rules, TLS): mounted copies override them.
COPY deploy ./deploy
RUN pip install --no-cache-dir . && useradd --create-home --uid 1000 arm
USER arm
EXPOSE 7447
CMD ["armctl", "up", "--sim", "--listen", "tcp/0.0.0.0:7447"]
