"""HTTP clients of the PriorDrive service (httpx). They talk HTTP and share only the wire schemas."""
