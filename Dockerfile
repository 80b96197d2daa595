FROM python:3.11-slim
WORKDIR /app
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
COPY model model
COPY service service
COPY clients clients
COPY cli cli
COPY migrations migrations
RUN pip install --no-cache-dir .
EXPOSE 8000
CMD ["sh", "-c", "priordrive db upgrade && priordrive serve --host 0.0.0.0 --port 8000 --workers ${PRIORDRIVE_WORKERS}"]
