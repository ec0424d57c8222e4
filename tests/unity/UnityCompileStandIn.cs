// The rest of the UnityEngine surface SuitlinkReceiver.cs touches (MonoBehaviour, Animator,
// attributes, Time, GUI, Debug), as empty shells: enough for Mono to compile the MonoBehaviour,
// so a typo in it fails a test here rather than in a user's editor. Nothing here runs.
using System;

namespace UnityEngine
{
    public class Object { }
    public class Component : Object
    {
        public Transform transform = new Transform("component", null);
        public GameObject gameObject => null;
        public T GetComponent<T>() where T : class => null;
    }
    public class Behaviour : Component { public bool enabled = true; }
    public class MonoBehaviour : Behaviour { }
    public class Animator : Behaviour
    {
        public bool isHuman => false;
        public Transform GetBoneTransform(HumanBodyBones bone) => null;
    }
    public static class Debug { public static void LogWarning(object message) { } }
    public static class Time { public static float time => 0f; }
    public struct Rect { public Rect(float x, float y, float w, float h) { } }
    public static class GUI { public static void Label(Rect r, string text) { } }
    [AttributeUsage(AttributeTargets.Field)] public class TooltipAttribute : Attribute
    { public TooltipAttribute(string tooltip) { } }
    [AttributeUsage(AttributeTargets.Field)] public class RangeAttribute : Attribute
    { public RangeAttribute(float min, float max) { } }
    [AttributeUsage(AttributeTargets.Method)] public class ContextMenu : Attribute
    { public ContextMenu(string name) { } }
}

namespace UnityEngine
{
    public enum PrimitiveType { Sphere, Capsule, Cylinder, Cube, Plane, Quad }
    public class GameObject : Object
    {
        public Transform transform;
        public GameObject(string name) { transform = new Transform(name, null); }
        public static GameObject CreatePrimitive(PrimitiveType type) => new GameObject(type.ToString());
        public T AddComponent<T>() where T : Component, new() => new T();
    }
}

namespace UnityEngine
{
    public partial struct Quaternion
    {
        public static Quaternion FromToRotation(Vector3 from, Vector3 to) => identity;
    }
    public partial class Transform
    {
        public Vector3 localScale = new Vector3(1, 1, 1);
    }
}

namespace UnityEngine
{
    public static class GUILayout { public static bool Button(string text) => false; }
    public class ScriptableObject : Object { }
}

namespace UnityEditor
{
    [AttributeUsage(AttributeTargets.Class)] public class CustomEditor : Attribute
    { public CustomEditor(Type inspected) { } }
    public class Editor : UnityEngine.ScriptableObject
    {
        public UnityEngine.Object target;
        public virtual void OnInspectorGUI() { }
        public bool DrawDefaultInspector() => true;
    }
    public static class Undo { public static void RecordObject(UnityEngine.Object o, string name) { } }
    public static class EditorUtility { public static void SetDirty(UnityEngine.Object o) { } }
}
