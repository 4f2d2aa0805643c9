"""multion.metrics"""
