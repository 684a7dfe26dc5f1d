"""cf_recognition: EM-GMM contact-formation recognition for force-controlled assembly.

The numeric core (``gmm``, ``features``, ``classifier``, ``model_io``, ``dataset``) imports
neither rclpy nor any message package; the ``*_node`` modules are thin rclpy shells over it.
"""
from cf_recognition.errors import CFRecognitionError

__all__ = ['CFRecognitionError']
__version__ = '0.1.0'
