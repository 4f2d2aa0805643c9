"""multion.core"""
