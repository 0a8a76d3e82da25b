# One image for every padland service; docker-compose.yml chooses the command.
FROM python:3.11-slim
# libgl/glib are not needed by opencv-python-headless; libgomp is (OpenCV's threading).
RUN apt-get update && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/padland
COPY pyproject.toml README.md ./
COPY schemas ./schemas
COPY services ./services
RUN pip install --no-cache-dir .
ENTRYPOINT []
CMD ["padland", "--help"]
