"""placeholder"""
class CalibrationReport: pass
class NominalStream: pass
def calibrate(): pass
