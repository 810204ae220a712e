"""The read-only data service: ``build_app(settings)`` (FastAPI), served by ``bendlab serve``."""

from bendlab.service.app import TOKEN_ENV, ServiceSettings, build_app, is_loopback

__all__ = ["TOKEN_ENV", "ServiceSettings", "build_app", "is_loopback"]
