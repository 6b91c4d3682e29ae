# The one image of the clinic's services (docker-compose.yml): genu api, genu core, genu viewer.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/venv/bin:$PATH

RUN python -m venv /opt/venv

WORKDIR /opt/genu
# The lock alone first, so that this layer is rebuilt only when the lock changes. requirements.lock is the one
# locked environment and includes the dev extra (pytest, ruff, hypothesis, httpx, schemathesis, playwright's
# driver without a browser): they are installed too and nothing runs them; accepted, so that the image holds
# exactly the hash-checked set the tests ran on.
COPY requirements.lock .
RUN pip install --require-hashes -r requirements.lock

COPY . .
# Editable, as in the README: backend/migrate.py finds migrations/ beside the backend package, which an install
# into site-packages would leave behind. The install compiles the kinematics kernels (controlcore/_kernels.c):
# the compiler is installed and removed within this one layer.
RUN apt-get update && apt-get install -y --no-install-recommends gcc libc6-dev \
    && pip install --no-deps -e . && genu --help > /dev/null \
    && apt-get purge -y --auto-remove gcc libc6-dev && rm -rf /var/lib/apt/lists/*

# Not root at run time. /var/lib/genu/logs exists and is the user's so that a named volume mounted there (the
# cores' session logs) starts out writable by it.
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/genu --create-home --shell /usr/sbin/nologin genu \
    && mkdir -p /var/lib/genu/logs && chown -R genu:genu /var/lib/genu
USER genu

EXPOSE 8000 8080
CMD ["genu", "api", "--host", "0.0.0.0", "--port", "8000"]
