using UnityEditor;
using UnityEngine;

namespace Suitlink.EditorTools
{
    [CustomEditor(typeof(SuitlinkReceiver))]
    public class SuitlinkReceiverEditor : Editor
    {
        public override void OnInspectorGUI()
        {
            DrawDefaultInspector();
            if (GUILayout.Button("Self-binding bones"))
            {
                var r = (SuitlinkReceiver)target;
                Undo.RecordObject(r, "Self-binding bones");
                r.SelfBind();
                EditorUtility.SetDirty(r);
            }
        }
    }
}
